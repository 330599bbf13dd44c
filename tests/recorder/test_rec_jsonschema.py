"""Each message class's JSON schema accepts what that class puts on the wire and refuses what it would."""
from __future__ import annotations

import base64
import json
import re

import pytest

from protocol import messages as m
from protocol.jsonschema import json_schema, schema_bytes
from tests.foundation.test_protocol import sample

# The keywords protocol.jsonschema emits; a schema using any other would fail here, not silently pass.
KNOWN = {"$schema", "$id", "$defs", "$ref", "title", "description", "type", "const", "enum", "properties",
         "required", "additionalProperties", "items", "prefixItems", "minItems", "maxItems", "minimum",
         "anyOf", "allOf", "contentEncoding"}


def _json_like(obj):
    """A wire map as a JSON tool sees it: bytes as base64 strings."""
    if isinstance(obj, bytes):
        return base64.b64encode(obj).decode()
    if isinstance(obj, dict):
        return {k: _json_like(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_json_like(v) for v in obj]
    return obj


def validate(inst, s, root, path="$"):
    """A small draft 2020-12 validator for the keywords above; returns a list of errors."""
    assert set(s) <= KNOWN, f"{path}: unexpected keywords {set(s) - KNOWN}"
    errs = []
    if "$ref" in s:
        name = s["$ref"].split("/")[-1]
        errs += validate(inst, root["$defs"][name], root, path)
    for sub in s.get("allOf", []):
        errs += validate(inst, sub, root, path)
    if "anyOf" in s and not any(not validate(inst, sub, root, path) for sub in s["anyOf"]):
        errs.append(f"{path}: matches no anyOf branch")
    t = s.get("type")
    types = {"object": dict, "array": list, "string": str, "boolean": bool, "null": type(None)}
    if t == "integer":
        if not isinstance(inst, int) or isinstance(inst, bool):
            errs.append(f"{path}: not an integer")
    elif t == "number":
        if not isinstance(inst, (int, float)) or isinstance(inst, bool):
            errs.append(f"{path}: not a number")
    elif t is not None and not isinstance(inst, types[t]):
        return errs + [f"{path}: not {t}"]
    if "const" in s and inst != s["const"]:
        errs.append(f"{path}: {inst!r} != {s['const']!r}")
    if "enum" in s and inst not in s["enum"]:
        errs.append(f"{path}: {inst!r} not in enum")
    if "minimum" in s and isinstance(inst, (int, float)) and inst < s["minimum"]:
        errs.append(f"{path}: below minimum")
    if isinstance(inst, dict) and t == "object":
        props = s.get("properties", {})
        errs += [f"{path}: missing {r}" for r in s.get("required", []) if r not in inst]
        if s.get("additionalProperties") is False:
            errs += [f"{path}: extra {k}" for k in inst if k not in props]
        for k, v in inst.items():
            if k in props:
                errs += validate(v, props[k], root, f"{path}.{k}")
    if isinstance(inst, list) and t == "array":
        if "minItems" in s and len(inst) < s["minItems"] or "maxItems" in s and len(inst) > s["maxItems"]:
            errs.append(f"{path}: {len(inst)} items")
        prefix = s.get("prefixItems", [])
        for i, v in enumerate(inst):
            sub = prefix[i] if i < len(prefix) else s.get("items", True)
            if sub is False:
                errs.append(f"{path}[{i}]: no item allowed here")
            elif sub is not True:
                errs += validate(v, sub, root, f"{path}[{i}]")
    return errs


@pytest.mark.parametrize("cls", m.ALL_MESSAGES, ids=lambda c: c.__name__)
def test_schema_accepts_the_wire_form(cls):
    s = json_schema(cls)
    assert s["title"] == cls.SCHEMA and s["type"] == "object"
    assert json.loads(schema_bytes(cls)) == s  # what goes into MCAP is this, as JSON
    wire = _json_like(sample(cls).to_wire())
    assert validate(wire, s, s) == []
    assert set(s["required"]) == set(wire)


def test_units_dtype_and_shape_are_in_the_schema():
    s = json_schema(m.AsapPose)
    p = s["properties"]["platform_p_mm"]
    assert "unit: mm" in p["description"] and "float64" in p["description"]
    assert p["properties"]["dtype"]["const"] == "float64"
    assert p["properties"]["shape"]["prefixItems"] == [{"const": 3}]
    assert "unit: ns" in s["properties"]["stamp_ns"]["description"]
    free = json_schema(m.OperatorTargets)["properties"]["targets_mm"]["properties"]["shape"]
    assert free["prefixItems"][0] == {"type": "integer", "minimum": 0} and free["prefixItems"][1] == {"const": 3}
    cam = json_schema(m.CameraFrame)["properties"]
    assert cam["encoding"]["enum"] == ["bgr8", "jpeg", "png", "webp", "h264"]
    assert cam["data"]["contentEncoding"] == "base64"
    prog = json_schema(m.ControllerProgram)
    assert prog["properties"]["waypoints"]["items"]["$ref"] == "#/$defs/micron.Waypoint"
    assert "micron.Waypoint" in prog["$defs"] and "micron.Zone" in prog["$defs"]


def test_schema_refuses_what_the_codec_refuses():
    s = json_schema(m.AsapPose)
    good = _json_like(sample(m.AsapPose).to_wire())
    bad_dtype = json.loads(json.dumps(good))
    bad_dtype["platform_p_mm"]["dtype"] = "float32"
    bad_shape = json.loads(json.dumps(good))
    bad_shape["platform_p_mm"]["shape"] = [4]
    missing = {k: v for k, v in good.items() if k != "seq"}
    wrong_type = dict(good, lockstep=1)
    version = dict(good, schema_version=2)
    for bad in (bad_dtype, bad_shape, missing, wrong_type, version):
        assert validate(bad, s, s), bad
    opt = json_schema(m.VisionReply)
    wire = _json_like(sample(m.VisionReply).to_wire())
    assert validate(dict(wire, calibration=None), opt, opt) == []
    assert validate(dict(wire, calibration=5), opt, opt)
    assert re.search(r"finite", s["properties"]["platform_p_mm"]["properties"]["data"]["description"])
