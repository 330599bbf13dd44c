"""JSON Schema (draft 2020-12) of each message class, in the two JSON forms a message takes.

WIRE, what the recorder attaches to MCAP channels, describes the msgpack map a message is on the
wire (`Message.to_wire`): `schema` and `schema_version` as constants, then every field. Units and
docs go into `description`. A numpy array is an object `{dtype, shape, data}` with the dtype and
every fixed dimension as constants; `data` holds prod(shape) * itemsize little-endian C-order bytes
(JSON Schema cannot count bytes, so that part is in the description). Bytes follow the Foxglove
convention for binary in JSON (`{"type": "string", "contentEncoding": "base64"}`); in msgpack they
are `bin`. Nested messages are `$ref`s into `$defs`, keyed by their schema name.

VIEW, what the Foxglove export and bridge write (services/scene/jsonview.py), describes the same
message as plain JSON: arrays as nested lists of numbers of their shape, nested messages written
out in place (not every JSON schema reader follows refs), and non-finite floats as null where a
field allows them (JSON has no NaN).

No custom keywords, so strict validators accept both.
"""
from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from typing import Any

import numpy as np

from protocol.codec import Message, Spec

DRAFT = "https://json-schema.org/draft/2020-12/schema"
SCHEMA_ENCODING = "jsonschema"  # MCAP's well-known name


@dataclass(frozen=True)
class Form:
    """How a message is written as JSON, which is what its schema in this form describes."""
    name: str
    arrays_as_lists: bool     # nested lists of numbers, not {dtype, shape, data}
    inline_messages: bool     # nested messages written out, not $refs into $defs
    nonfinite_as_null: bool   # NaN and inf (where a field allows them) become null


WIRE = Form("wire", arrays_as_lists=False, inline_messages=False, nonfinite_as_null=False)
VIEW = Form("view", arrays_as_lists=True, inline_messages=True, nonfinite_as_null=True)


def json_schema(cls: type[Message], form: Form = WIRE) -> dict:
    """The JSON schema of one message class in one form (a fresh dict each call)."""
    defs: dict[str, dict] = {}
    body = _object(cls, defs, form, root=True)
    suffix = "" if form is WIRE else f":{form.name}"
    out = {"$schema": DRAFT, "$id": f"urn:micron:schema:{cls.SCHEMA}:v{cls.VERSION}{suffix}", "title": cls.SCHEMA}
    out.update(body)
    if defs:
        out["$defs"] = defs
    return out


@functools.lru_cache(maxsize=None)
def schema_bytes(cls: type[Message], form: Form = WIRE) -> bytes:
    """The schema as UTF-8 JSON, what an MCAP Schema record holds (cached: one per class and form)."""
    return json.dumps(json_schema(cls, form), separators=(",", ":"), ensure_ascii=False).encode()


def unknown_schema(detail: str = "") -> dict:
    """Accepts anything: the schema of payloads whose `schema` field names no known class."""
    return {"$schema": DRAFT, "title": "unknown",
            "description": "payload whose schema this recorder did not know" + (f": {detail}" if detail else "")}


# ---------------------------------------------------------------- building blocks

def _class_doc(cls: type) -> str:
    doc = (cls.__doc__ or "").strip()
    # dataclasses without a docstring get their signature as __doc__: not a description
    return "" if doc.startswith(cls.__name__ + "(") else " ".join(doc.split())


def _object(cls: type[Message], defs: dict[str, dict], form: Form, root: bool = False) -> dict:
    props: dict[str, Any] = {
        "schema": {"const": cls.SCHEMA, "description": "schema name"},
        "schema_version": {"const": cls.VERSION, "description": "schema version"},
    }
    for name, spec in cls.specs().items():
        props[name] = _field(spec, defs, form)
    out: dict[str, Any] = {"type": "object"}
    if not root:
        out["title"] = cls.SCHEMA
    doc = _class_doc(cls)
    if doc:
        out["description"] = doc
    out.update(properties=props, required=list(props), additionalProperties=False)
    return out


def _ref(cls: type[Message], defs: dict[str, dict]) -> dict:
    if cls.SCHEMA not in defs:
        defs[cls.SCHEMA] = {}  # placeholder first: a class that nests itself does not recurse forever
        defs[cls.SCHEMA] = _object(cls, defs, WIRE)
    return {"$ref": f"#/$defs/{cls.SCHEMA}"}


def _describe(spec: Spec, extra: str = "") -> str:
    parts = [spec.doc] if spec.doc else []
    notes = [f"unit: {spec.unit}"] if spec.unit else []
    if extra:
        notes.append(extra)
    if notes:
        parts.append("(" + "; ".join(notes) + ")")
    return " ".join(parts)


def _bytes(description: str) -> dict:
    return {"type": "string", "contentEncoding": "base64", "description": description}


def _field(spec: Spec, defs: dict[str, dict], form: Form) -> dict:
    k = spec.kind
    extra = ""
    if k == "int":
        s: dict[str, Any] = {"type": "integer"}
    elif k == "float":
        s = _number(spec, "f", form)
        extra = "finite" if spec.finite else ""
    elif k == "bool":
        s = {"type": "boolean"}
    elif k == "str":
        s = {"type": "string"}
        if spec.choices is not None:
            s["enum"] = list(spec.choices)
    elif k == "bytes":
        s = {"type": "string", "contentEncoding": "base64"}
        extra = "binary; msgpack bin on the wire"
    elif k == "dict":
        s = {"type": "object"}
        extra = "free-form map"
    elif k == "list":
        s = {"type": "array", "items": _field(spec.item, defs, form)}
    elif k == "msg":
        s = _object(spec.msg, defs, form) if form.inline_messages else _ref(spec.msg, defs)
    elif k == "array":
        s, extra = _array_lists(spec, form) if form.arrays_as_lists else _array(spec)
    else:
        raise ValueError(f"no JSON schema for field kind {k!r}")
    desc = _describe(spec, extra)
    if spec.optional:
        s = {"anyOf": [s, {"type": "null"}]}
    if desc:
        s = dict(s, description=desc) if "$ref" not in s else {"allOf": [s], "description": desc}
    return s


def _number(spec: Spec, kind: str, form: Form) -> dict:
    """A number of numpy kind `kind` ("f", "i", "u"); null too where a NaN may be written as one."""
    if kind == "f" and form.nonfinite_as_null and not spec.finite:
        return {"type": ["number", "null"]}
    return {"type": "integer" if kind in "iu" else "number"}


def _array_lists(spec: Spec, form: Form) -> tuple[dict, str]:
    """Nested lists, outermost dimension first; a fixed dimension fixes the list's length."""
    dt = np.dtype(spec.dtype)
    s = _number(spec, dt.kind, form)
    for d in reversed(spec.shape or ()):
        s = {"type": "array", "items": s}
        if d is not None:
            s["minItems"] = s["maxItems"] = d
    shape_txt = "[" + ", ".join("N" if d is None else str(d) for d in spec.shape or ()) + "]"
    return s, f"{dt.name} {shape_txt} as nested lists"


def _array(spec: Spec) -> tuple[dict, str]:
    dt = np.dtype(spec.dtype)
    dims = spec.shape or ()
    shape_txt = "[" + ", ".join("N" if d is None else str(d) for d in dims) + "]"
    shape = {"type": "array",
             "prefixItems": [{"type": "integer", "minimum": 0} if d is None else {"const": d} for d in dims],
             "items": False, "minItems": len(dims), "maxItems": len(dims),
             "description": f"shape {shape_txt}" + (" (N: any length)" if None in dims else "")}
    finite = " finite values only;" if spec.finite and dt.kind == "f" else ""
    data = _bytes(f"prod(shape) * {dt.itemsize} bytes, {dt.name} little-endian, C order;{finite}".rstrip(";"))
    s = {"type": "object",
         "properties": {"dtype": {"const": dt.name, "description": "numpy dtype name"}, "shape": shape,
                        "data": data},
         "required": ["dtype", "shape", "data"], "additionalProperties": False}
    return s, f"array {dt.name} {shape_txt}, little-endian C order"
