"""Every message class's decoder, fuzzed (hypothesis): any payload decodes to a valid message of that
class or raises DecodeError; nothing else escapes (no IndexError, ValueError, OverflowError, ...)."""
from __future__ import annotations

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import protocol
from protocol import messages as m
from protocol.codec import DecodeError, Spec

FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))

plain = st.recursive(
    st.none() | st.booleans() | st.integers(min_value=-2 ** 63, max_value=2 ** 64 - 1)
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=8) | st.binary(max_size=16),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=6), children, max_size=4),
    max_leaves=12)


def sample_value(spec: Spec):
    """A plausible wire value for a field (then mutated by the fuzzer)."""
    k = spec.kind
    if k == "array":
        shape = [1 if d is None else d for d in spec.shape]
        arr = np.zeros(shape, dtype=np.dtype(spec.dtype).newbyteorder("<"))
        return {"dtype": np.dtype(spec.dtype).name, "shape": shape, "data": arr.tobytes()}
    if k == "msg":
        return wire_sample(spec.msg)
    return {"int": 0, "float": 1.0, "bool": False, "bytes": b"", "dict": {}, "list": [],
            "str": spec.choices[0] if spec.choices else "x"}[k]


def wire_sample(cls) -> dict:
    out = {"schema": cls.SCHEMA, "schema_version": cls.VERSION}
    for name, spec in cls.specs().items():
        out[name] = sample_value(spec)
    return out


def decodes_or_refuses(payload: bytes, cls) -> None:
    try:
        msg = protocol.decode(payload, cls, "fuzz")
    except DecodeError:
        return
    assert isinstance(msg, cls)
    m_again = protocol.decode(msg.encode(), cls, "fuzz")     # what was accepted is valid: it round-trips
    assert isinstance(m_again, cls)


CLASSES = list(m.ALL_MESSAGES)


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
@FUZZ
@given(data=st.binary(max_size=64))
def test_random_bytes(cls, data):
    decodes_or_refuses(data, cls)


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
@FUZZ
@given(st.data())
def test_mutated_fields(cls, data):
    wire = wire_sample(cls)
    names = list(cls.specs())
    for name in data.draw(st.lists(st.sampled_from(names), max_size=3, unique=True)):
        choice = data.draw(st.integers(0, 3))
        if choice == 0:
            del wire[name]
        elif choice == 1 and cls.specs()[name].kind == "array":
            arr = dict(wire[name])
            arr[data.draw(st.sampled_from(["dtype", "shape", "data"]))] = data.draw(
                plain | st.lists(st.integers(min_value=-1, max_value=2 ** 40), max_size=3))
            wire[name] = arr
        else:
            wire[name] = data.draw(plain)
    if data.draw(st.booleans()):
        wire[data.draw(st.sampled_from(["schema", "schema_version"]))] = data.draw(plain)
    decodes_or_refuses(msgpack.packb(wire, use_bin_type=True), cls)


def test_huge_array_shapes_are_refused_not_raised():
    wire = wire_sample(m.OperatorTargets)
    for shape in ([2 ** 32, 2 ** 32], [2 ** 62, 3], [2 ** 61, 3], [0, 3]):
        wire["targets_mm"] = {"dtype": "float64", "shape": shape, "data": b""}
        decodes_or_refuses(msgpack.packb(wire, use_bin_type=True), m.OperatorTargets)
