"""Every message round-trips; each kind of bad input is refused with the one named error."""
from __future__ import annotations

import msgpack
import numpy as np
import pytest

import protocol
from protocol import keys as K
from protocol import messages as m
from protocol.codec import DecodeError, Spec


def sample_value(spec: Spec, rng: np.random.Generator):
    if spec.kind == "array":
        shape = tuple(3 if d is None else d for d in spec.shape)
        if np.dtype(spec.dtype).kind == "f":
            return rng.normal(size=shape).astype(spec.dtype)
        return rng.integers(0, 100, size=shape).astype(spec.dtype)
    if spec.kind == "msg":
        return sample(spec.msg, rng)
    if spec.kind == "list":
        return [sample_value(spec.item, rng) for _ in range(2)]
    if spec.kind == "str":
        return spec.choices[-1] if spec.choices else "text"
    return {"int": 7, "float": 1.5, "bool": True, "bytes": b"\x00\x01", "dict": {"a": 1, "b": [1, 2]}}[spec.kind]


def sample(cls, rng=None):
    rng = rng or np.random.default_rng(0)
    values = {name: sample_value(spec, rng) for name, spec in cls.specs().items()}
    if cls is m.DevicePlan:    # what validate() asks beyond types
        values["plane_normal"] = values["plane_normal"] / np.linalg.norm(values["plane_normal"])
        values["tip_offset_mm"] = np.array([0.0, 0.0, 54.0])
        values["target_ids"] = np.arange(len(values["targets_mm"]), dtype=np.int64)
        values["tolerance_um"] = 100.0
    return cls(**values)


def equal(a, b) -> bool:
    if isinstance(a, m.Message):
        return type(a) is type(b) and all(equal(getattr(a, f), getattr(b, f)) for f in a.specs())
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)
    if isinstance(a, list):
        return len(a) == len(b) and all(equal(x, y) for x, y in zip(a, b))
    return a == b


@pytest.mark.parametrize("cls", m.ALL_MESSAGES, ids=lambda c: c.__name__)
def test_round_trip(cls):
    msg = sample(cls)
    back = protocol.decode(msg.encode(), cls, "test/key")
    assert equal(msg, back)
    assert protocol.decode_any(msg.encode(), m.REGISTRY, "k").__class__ is cls


def test_every_key_has_a_message_class():
    for s in K.KEYS:
        assert issubclass(s.msg, protocol.Message)
    assert K.spec_for("micron/rig0/vision/heartbeat").msg is m.Heartbeat
    assert K.spec_for("device/asap/pose").msg is m.AsapPose


def _pose_wire():
    return sample(m.AsapPose).to_wire()


def _refused(obj, field, reason_part, cls=m.AsapPose):
    payload = obj if isinstance(obj, bytes) else msgpack.packb(obj, use_bin_type=True)
    with pytest.raises(DecodeError) as exc:
        protocol.decode(payload, cls, "micron/rig0/device/asap/pose")
    assert exc.value.key == "micron/rig0/device/asap/pose"
    assert exc.value.field == field
    assert reason_part in exc.value.reason
    assert "device/asap/pose" in str(exc.value) and field in str(exc.value)


def test_truncated_bytes():
    _refused(sample(m.AsapPose).encode()[:-7], "<payload>", "not valid msgpack")


def test_not_a_map():
    _refused(msgpack.packb([1, 2, 3]), "<message>", "expected a map")


def test_wrong_type():
    w = _pose_wire()
    w["seq"] = "seven"
    _refused(w, "seq", "expected int")
    w = _pose_wire()
    w["lockstep"] = 1
    _refused(w, "lockstep", "expected bool")


def test_wrong_shape():
    w = _pose_wire()
    w["platform_p_mm"] = {"dtype": "float64", "shape": [2], "data": np.zeros(2).tobytes()}
    _refused(w, "platform_p_mm", "shape")


def test_wrong_dtype_and_length():
    w = _pose_wire()
    w["platform_p_mm"] = {"dtype": "float32", "shape": [3], "data": np.zeros(3, np.float32).tobytes()}
    _refused(w, "platform_p_mm", "dtype")
    w = _pose_wire()
    w["platform_p_mm"] = {"dtype": "float64", "shape": [3], "data": b"\x00" * 5}
    _refused(w, "platform_p_mm", "bytes of data")


def test_nan_refused():
    w = _pose_wire()
    w["platform_p_mm"] = {"dtype": "float64", "shape": [3], "data": np.array([0, np.nan, 1.0]).tobytes()}
    _refused(w, "platform_p_mm", "NaN")
    # a 3x3 array (checked value by value) and a 40x3 one (checked by numpy) both refuse a non-finite value
    for cls, field, shape in ((m.Surface, "H", (3, 3)), (m.DevicePlan, "targets_mm", (40, 3))):
        arr = np.zeros(shape)
        arr[-1, -1] = np.inf
        w = sample(cls).to_wire()
        w[field] = {"dtype": "float64", "shape": list(shape), "data": arr.tobytes()}
        with pytest.raises(DecodeError, match=f"field '{field}': array holds NaN or infinity"):
            protocol.decode(msgpack.packb(w), cls, "k")
    ev = sample(m.VisionResult).to_wire()
    ev["stamp_ns"] = 5
    st = sample(m.ControllerState).to_wire()
    st["beam_error_um"] = float("inf")
    with pytest.raises(DecodeError, match="not finite"):
        protocol.decode(msgpack.packb(st), m.ControllerState, "k")


def test_unknown_version():
    w = _pose_wire()
    w["schema_version"] = 99
    _refused(w, "schema_version", "unknown version 99")


def test_unknown_schema():
    w = _pose_wire()
    w["schema"] = "micron.Nonsense"
    _refused(w, "schema", "expected 'micron.AsapPose'")
    with pytest.raises(DecodeError, match="unknown schema"):
        protocol.decode_any(msgpack.packb(w), m.REGISTRY, "k")


def test_missing_field_and_bad_choice():
    w = _pose_wire()
    del w["handle_p_mm"]
    _refused(w, "handle_p_mm", "missing")
    f = sample(m.CameraFrame).to_wire()
    f["camera"] = "middle"
    with pytest.raises(DecodeError, match="not one of"):
        protocol.decode(msgpack.packb(f), m.CameraFrame, "k")


def test_a_field_added_with_a_default_decodes_from_an_older_sender():
    """Score.photo_summary came later, with a default: a Score recorded before it still decodes (with the
    default); a field without a default is still refused when missing."""
    w = sample(m.Score).to_wire()
    del w["photo_summary"]
    assert protocol.decode(msgpack.packb(w), m.Score, "k").photo_summary == {}
    del w["image_summary"]
    _refused_as(w, m.Score, "image_summary", "missing")


def _refused_as(wire, cls, field, reason):
    with pytest.raises(DecodeError) as e:
        protocol.decode(msgpack.packb(wire), cls, "some/key")
    assert e.value.field == field and reason in e.value.reason


def test_protocol_doc_is_current():
    from protocol import docgen
    assert docgen.main(["--check"]) == 0, "docs/protocol.md is stale: run python -m protocol.docgen"


def _program(**kw):
    base = dict(program_id=1, kind="hold", waypoints=[], targets_mm=np.zeros((0, 3)), target_ids=np.zeros(0, np.int64),
                threshold_um=100.0, d_lim_mm=3.0, rcm_mm=np.zeros(3), mode="automated", rate_hz=1.0, zones=[],
                tracking=False, calibration_id=-1, surface_id=-1, operator_enable=False)
    return m.ControllerProgram(**{**base, **kw})


@pytest.mark.parametrize("kw,field", [
    (dict(kind="hold"), "waypoints"),                                            # the empty hold
    (dict(kind="trajectory"), "waypoints"),
    (dict(kind="treat"), "targets_mm"),
    (dict(kind="treat", targets_mm=np.zeros((2, 3)), target_ids=np.array([1, 1])), "target_ids"),
    (dict(kind="treat", targets_mm=np.zeros((1, 3)), target_ids=np.array([1]), threshold_um=0.0), "threshold_um"),
    (dict(kind="treat", targets_mm=np.zeros((1, 3)), target_ids=np.array([1]), threshold_um=1e12), "threshold_um"),
])
def test_programs_that_make_no_sense_are_refused_at_decode(kw, field):
    with pytest.raises(DecodeError) as exc:
        protocol.decode(_program(**kw).encode(), m.ControllerProgram, "micron/rig0/controller/cmd")
    assert exc.value.field == field and exc.value.key == "micron/rig0/controller/cmd"


@pytest.mark.parametrize("threshold,rate,seed,field", [(0.0, 1.0, 1, "threshold_um"), (1001.0, 1.0, 1, "threshold_um"),
                                                        (100.0, 0.0, 1, "rate_hz"), (100.0, 1.0, -1, "seed")])
def test_session_starts_that_make_no_sense_are_refused(threshold, rate, seed, field):
    cmd = m.SessionCommand(command="start", scenario="clamped", threshold_um=threshold, rate_hz=rate, seed=seed,
                           pattern="", out_dir="/tmp/x", request_id=1, until="")
    with pytest.raises(DecodeError) as exc:
        protocol.decode(cmd.encode(), m.SessionCommand, "k")
    assert exc.value.field == field
