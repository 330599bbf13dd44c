"""msgpack on the wire, with validation on the way in.

Every message is a msgpack map holding `schema` and `schema_version` beside its fields. A numpy array is a
map `{"dtype": str, "shape": [int, ...], "data": bytes}` (little-endian, C order), so any msgpack
library can decode it without this project. Decoding checks types, shapes, dtypes, finiteness and
the schema version, and raises `DecodeError`, which names the key, the field and the reason.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any

import msgpack
import numpy as np


class ProtocolError(Exception):
    """Root of this package's errors."""


class DecodeError(ProtocolError):
    """A message that cannot be accepted: names the key, the field and the reason."""

    def __init__(self, key: str, field: str, reason: str):
        self.key, self.field, self.reason = key, field, reason
        super().__init__(f"rejected message on '{key}': field '{field}': {reason}")


class Invalid(ValueError):
    """Raised by a message's `validate()`: the field and why the value makes no sense."""

    def __init__(self, field: str, reason: str):
        self.field, self.reason = field, reason
        super().__init__(f"{field}: {reason}")


class EncodeError(ProtocolError):
    """A message object that does not fit its own schema (a bug in the sender)."""


# ---------------------------------------------------------------- field specs

@dataclasses.dataclass(frozen=True)
class Spec:
    """What one field may hold. `kind` is int, float, bool, str, bytes, array, list, dict, msg."""

    kind: str
    unit: str = ""
    doc: str = ""
    dtype: str | None = None          # arrays
    shape: tuple | None = None        # arrays; None in a dimension = any length
    item: "Spec | None" = None        # list items
    msg: type | None = None           # nested message class
    optional: bool = False            # may be None
    finite: bool = True               # floats and float arrays must be finite
    choices: tuple | None = None      # allowed str values


def F(kind: str, default: Any = dataclasses.MISSING, **spec: Any) -> Any:
    """A dataclass field carrying its wire spec in metadata."""
    meta = {"spec": Spec(kind=kind, **spec)}
    if default is dataclasses.MISSING:
        return dataclasses.field(metadata=meta)
    if isinstance(default, (list, dict)):
        return dataclasses.field(default_factory=lambda d=default: type(d)(d), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def A(shape: tuple, dtype: str = "float64", **spec: Any) -> Any:
    """An array field: shape may use None for a free dimension."""
    return F("array", shape=shape, dtype=dtype, **spec)


class Message:
    """Base of every wire message: subclasses are dataclasses with SCHEMA and VERSION."""

    SCHEMA: str = ""
    VERSION: int = 1

    @classmethod
    def specs(cls) -> dict[str, Spec]:
        # read once per class: poses cross the wire at 1 kHz, and dataclasses.fields is dear
        got = cls.__dict__.get("_specs")
        if got is None:
            got = {f.name: f.metadata["spec"] for f in dataclasses.fields(cls)}
            cls._specs = got
            cls._with_default = frozenset(f.name for f in dataclasses.fields(cls)
                                          if f.default is not dataclasses.MISSING
                                          or f.default_factory is not dataclasses.MISSING)
        return got

    def to_wire(self) -> dict:
        out: dict[str, Any] = {"schema": self.SCHEMA, "schema_version": self.VERSION}
        try:
            for name, spec in self.specs().items():
                out[name] = _to_wire(getattr(self, name), spec, name)
        except EncodeError as exc:   # the schema named here, once, not formatted for every field
            raise EncodeError(f"{self.SCHEMA}.{exc}") from None
        return out

    def encode(self) -> bytes:
        return msgpack.packb(self.to_wire(), use_bin_type=True)

    @classmethod
    def from_wire(cls, obj: Any, key: str = "?") -> "Message":
        if not isinstance(obj, dict):
            raise DecodeError(key, "<message>", f"expected a map, got {type(obj).__name__}")
        schema = obj.get("schema")
        if schema != cls.SCHEMA:
            raise DecodeError(key, "schema", f"expected '{cls.SCHEMA}', got {schema!r}")
        version = obj.get("schema_version")
        if version != cls.VERSION:
            raise DecodeError(key, "schema_version", f"unknown version {version!r} (this side speaks {cls.VERSION})")
        values = {}
        specs = cls.specs()
        defaults = cls._with_default
        for name, spec in specs.items():
            if name not in obj:
                if name in defaults:     # added later with a default: an older sender or recording lacks it
                    continue
                raise DecodeError(key, name, "missing")
            values[name] = _from_wire(obj[name], spec, key, name)
        msg = cls(**values)
        try:
            msg.validate()
        except Invalid as exc:
            raise DecodeError(key, exc.field, exc.reason) from None
        return msg

    def validate(self) -> None:
        """Meaning beyond types: raise Invalid(field, reason) for a value that makes no sense. Runs on
        every decode, so a service never sees such a message."""


def encode(msg: Message) -> bytes:
    return msg.encode()


def unpack(payload: bytes, key: str = "?") -> Any:
    try:
        return msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except Exception as exc:  # msgpack raises several types for truncated/garbled input
        raise DecodeError(key, "<payload>", f"not valid msgpack ({type(exc).__name__}: {exc})") from None


def decode(payload: bytes, cls: type[Message], key: str = "?") -> Message:
    return cls.from_wire(unpack(bytes(payload), key), key)


def decode_any(payload: bytes, registry: dict[str, type[Message]], key: str = "?") -> Message:
    """Decode by the schema name the message carries (the recorder and replay tools)."""
    obj = unpack(bytes(payload), key)
    schema = obj.get("schema") if isinstance(obj, dict) else None
    cls = registry.get(schema) if isinstance(schema, str) else None
    if cls is None:
        raise DecodeError(key, "schema", f"unknown schema {schema!r}")
    return cls.from_wire(obj, key)


# ---------------------------------------------------------------- conversions

def _to_wire(value: Any, spec: Spec, where: str) -> Any:
    if value is None:
        if spec.optional:
            return None
        raise EncodeError(f"{where}: None in a required field")
    k = spec.kind
    if k == "array":
        wire, name = _dtype(spec.dtype)
        arr = np.ascontiguousarray(value, dtype=wire)
        return {"dtype": name, "shape": list(arr.shape), "data": arr.tobytes()}
    if k == "msg":
        return value.to_wire()
    if k == "list":
        return [_to_wire(v, spec.item, where) for v in value]
    if k == "int":
        return int(value)
    if k == "float":
        return float(value)
    if k == "bool":
        return bool(value)
    if k == "dict":
        return {str(a): _plain(b) for a, b in value.items()}
    return value


_DTYPES: dict[str, tuple[np.dtype, str]] = {}


def _dtype(dtype: str) -> tuple[np.dtype, str]:
    """A field's little-endian wire dtype and its name, made once per dtype string."""
    got = _DTYPES.get(dtype)
    if got is None:
        got = _DTYPES[dtype] = (np.dtype(dtype).newbyteorder("<"), np.dtype(dtype).name)
    return got


def _plain(v: Any) -> Any:
    """Free-form dict values: numpy scalars and arrays become plain msgpack types."""
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, dict):
        return {str(a): _plain(b) for a, b in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(b) for b in v]
    return v


_SCALAR_TYPES = {"int": (int,), "float": (float, int), "bool": (bool,), "str": (str,), "bytes": (bytes,),
                 "dict": (dict,), "list": (list,)}


def _from_wire(v: Any, spec: Spec, key: str, name: str) -> Any:
    if v is None:
        if spec.optional:
            return None
        raise DecodeError(key, name, "null in a required field")
    k = spec.kind
    if k == "array":
        return _array_from_wire(v, spec, key, name)
    if k == "msg":
        return spec.msg.from_wire(v, key)
    types = _SCALAR_TYPES[k]
    # bool is an int subclass in Python: keep the two apart on the wire
    if not isinstance(v, types) or (k in ("int", "float") and isinstance(v, bool)):
        raise DecodeError(key, name, f"expected {k}, got {type(v).__name__}")
    if k == "float":
        v = float(v)
        if spec.finite and not math.isfinite(v):
            raise DecodeError(key, name, f"not finite ({v})")
    if k == "str" and spec.choices is not None and v not in spec.choices:
        raise DecodeError(key, name, f"{v!r} is not one of {list(spec.choices)}")
    if k == "list":
        return [_from_wire(item, spec.item, key, f"{name}[{i}]") for i, item in enumerate(v)]
    return v


def _array_from_wire(v: Any, spec: Spec, key: str, name: str) -> np.ndarray:
    if not isinstance(v, dict) or "dtype" not in v or "shape" not in v or "data" not in v:
        raise DecodeError(key, name, "expected an array map {dtype, shape, data}")
    dt, dt_name = _dtype(spec.dtype)
    if v["dtype"] != dt_name:
        raise DecodeError(key, name, f"dtype {v['dtype']!r}, expected {dt_name!r}")
    shape = v["shape"]
    if not isinstance(shape, list) or not all(isinstance(s, int) and s >= 0 for s in shape):
        raise DecodeError(key, name, f"bad shape {shape!r}")
    if spec.shape is not None:
        if len(shape) != len(spec.shape) or any(e is not None and e != s for e, s in zip(spec.shape, shape)):
            want = tuple("N" if e is None else e for e in spec.shape)
            raise DecodeError(key, name, f"shape {tuple(shape)}, expected {want}")
    data = v["data"]
    if not isinstance(data, bytes):
        raise DecodeError(key, name, "array data is not bytes")
    expected = math.prod(shape) * dt.itemsize   # Python ints: a huge shape cannot overflow into a match
    if len(data) != expected:
        raise DecodeError(key, name, f"{len(data)} bytes of data for shape {tuple(shape)} (expected {expected})")
    arr = np.frombuffer(data, dtype=dt).reshape(shape)
    if spec.finite and dt.kind == "f" and not (all(map(math.isfinite, arr.reshape(-1).tolist())) if arr.size <= 16
                                                 else np.isfinite(arr).all()):
        raise DecodeError(key, name, "array holds NaN or infinity")
    return arr.astype(arr.dtype.newbyteorder("="), copy=False)
