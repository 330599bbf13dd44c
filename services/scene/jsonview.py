"""A message as plain JSON, with a JSON schema to match: what Foxglove (and any JSON tool) reads.

The wire form keeps a numpy array as `{dtype, shape, data}` bytes, which a JSON tool cannot plot.
The view turns each array into nested lists of numbers of its shape (`tip_mm: [x, y, z]`, `M_left: [[...], [...], [...]]`), bytes into base64 strings (Foxglove's
convention for binary in JSON) and nested messages into nested objects, `schema` and
`schema_version` kept. Non-finite floats (only where a field allows them) become null, since JSON has
no NaN. The schemas are protocol/jsonschema.py's VIEW form: self-contained (no `$ref`), because
not every JSON schema reader follows refs.
"""
from __future__ import annotations

import base64
import json
import math
from typing import Any

import numpy as np

from protocol import jsonschema
from protocol.codec import Message, Spec

SCHEMA_ENCODING = jsonschema.SCHEMA_ENCODING
MESSAGE_ENCODING = "json"
UNKNOWN = "unknown"


# ---------------------------------------------------------------- schemas

def view_schema(cls: type[Message]) -> dict:
    """The JSON schema of `to_view(msg)` for messages of `cls` (a fresh dict each call)."""
    return jsonschema.json_schema(cls, jsonschema.VIEW)


def view_schema_bytes(cls: type[Message]) -> bytes:
    return jsonschema.schema_bytes(cls, jsonschema.VIEW)


def unknown_schema() -> dict:
    """Accepts any object: for payloads whose `schema` names no class this build knows."""
    return {"$schema": jsonschema.DRAFT, "title": UNKNOWN, "type": "object",
            "description": "a msgpack map of a schema this exporter does not know, converted as it is"}


# ---------------------------------------------------------------- values

def to_view(msg: Message) -> dict:
    """The JSON-ready dict of a decoded message."""
    out: dict[str, Any] = {"schema": msg.SCHEMA, "schema_version": msg.VERSION}
    for name, spec in msg.specs().items():
        out[name] = _value(getattr(msg, name), spec)
    return out


def _value(v: Any, spec: Spec) -> Any:
    if v is None:
        return None
    k = spec.kind
    if k == "array":
        return _finite_or_none(np.asarray(v).tolist())
    if k == "msg":
        return to_view(v)
    if k == "list":
        return [_value(x, spec.item) for x in v]
    if k == "bytes":
        return base64.b64encode(v).decode("ascii")
    if k in ("float", "dict"):
        return _finite_or_none(plain(v))
    return v


def _finite_or_none(v: Any) -> Any:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, list):
        return [_finite_or_none(x) for x in v]
    if isinstance(v, dict):
        return {k: _finite_or_none(x) for k, x in v.items()}
    return v


def plain(obj: Any) -> Any:
    """Any decoded msgpack value as JSON-ready data: array maps become nested lists, bytes base64."""
    if isinstance(obj, dict):
        if set(obj) == {"dtype", "shape", "data"} and isinstance(obj.get("data"), bytes):
            try:
                arr = np.frombuffer(obj["data"], np.dtype(obj["dtype"]).newbyteorder("<")).reshape(obj["shape"])
                return _finite_or_none(arr.tolist())
            except (TypeError, ValueError):
                pass  # not an array after all: converted as a map below
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, bytes):
        return base64.b64encode(obj).decode("ascii")
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def dumps(view: Any) -> bytes:
    """Compact UTF-8 JSON (allow_nan off: a NaN left anywhere is a bug here, not a silent 'NaN')."""
    return json.dumps(view, separators=(",", ":"), allow_nan=False).encode()
