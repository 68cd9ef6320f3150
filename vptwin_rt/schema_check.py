"""A validator for the JSON-Schema subset the prompt schema files use (no `jsonschema` dependency).

`problems(doc, schema)` returns every violation as one line with its JSON path ("$.steps[2].jaw_m: 0.1 is above
the maximum 0.08"), empty when the document is valid. Supported keywords: type (one or a list), enum, const,
required, properties, additionalProperties (false or a schema), items, minItems, maxItems, minLength, maxLength,
pattern, minimum, maximum, exclusiveMinimum, exclusiveMaximum; annotations ($schema, $id, title, description)
are ignored. A schema using any other keyword is a programming error (`check_schema` raises), so a schema file
can never silently ask for more than is checked.
"""

from __future__ import annotations

import json
import re

ANNOTATIONS = frozenset({"$schema", "$id", "title", "description"})
KEYWORDS = frozenset({"type", "enum", "const", "required", "properties", "additionalProperties", "items", "minItems",
                      "maxItems", "minLength", "maxLength", "pattern", "minimum", "maximum", "exclusiveMinimum",
                      "exclusiveMaximum"})
_TYPES = {
    "object": lambda v: isinstance(v, dict),
    "array": lambda v: isinstance(v, list),
    "string": lambda v: isinstance(v, str),
    "integer": lambda v: (isinstance(v, int) and not isinstance(v, bool)) or (isinstance(v, float) and v.is_integer()),
    "number": lambda v: isinstance(v, int | float) and not isinstance(v, bool),
    "boolean": lambda v: isinstance(v, bool),
    "null": lambda v: v is None,
}


def check_schema(schema: dict, path: str = "#") -> None:
    """Raise ValueError when `schema` uses a keyword (or type name) outside the supported subset."""
    if not isinstance(schema, dict):
        raise ValueError(f"{path}: a schema must be an object, got {type(schema).__name__}")
    unknown = set(schema) - KEYWORDS - ANNOTATIONS
    if unknown:
        raise ValueError(f"{path}: unsupported JSON-Schema keyword(s) {', '.join(sorted(unknown))}")
    types = schema.get("type", [])
    for t in [types] if isinstance(types, str) else types:
        if t not in _TYPES:
            raise ValueError(f"{path}: unknown type {t!r}")
    for key, sub in schema.get("properties", {}).items():
        check_schema(sub, f"{path}/properties/{key}")
    if isinstance(schema.get("additionalProperties"), dict):
        check_schema(schema["additionalProperties"], f"{path}/additionalProperties")
    if "items" in schema:
        check_schema(schema["items"], f"{path}/items")


def problems(doc, schema: dict, path: str = "$") -> list[str]:
    """Every violation of `schema` by `doc`, one line each (see module doc); [] when valid."""
    out: list[str] = []
    types = schema.get("type")
    if types is not None:
        names = [types] if isinstance(types, str) else list(types)
        if not any(_TYPES[t](doc) for t in names):
            return [f"{path}: expected {' or '.join(names)}, got {_show(doc)}"]
    if "enum" in schema and doc not in schema["enum"]:
        out.append(f"{path}: {_show(doc)} is not one of {', '.join(json.dumps(e) for e in schema['enum'])}")
    if "const" in schema and doc != schema["const"]:
        out.append(f"{path}: expected {json.dumps(schema['const'])}, got {_show(doc)}")
    if isinstance(doc, dict):
        for key in schema.get("required", ()):
            if key not in doc:
                out.append(f"{path}: missing required key {key!r}")
        props = schema.get("properties", {})
        extra = schema.get("additionalProperties", True)
        for key, value in doc.items():
            where = f"{path}.{key}"
            if key in props:
                out += problems(value, props[key], where)
            elif extra is False:
                out.append(f"{where}: unexpected key (allowed: {', '.join(props) or 'none'})")
            elif isinstance(extra, dict):
                out += problems(value, extra, where)
    if isinstance(doc, list):
        if "minItems" in schema and len(doc) < schema["minItems"]:
            out.append(f"{path}: {len(doc)} items, expected at least {schema['minItems']}")
        if "maxItems" in schema and len(doc) > schema["maxItems"]:
            out.append(f"{path}: {len(doc)} items, expected at most {schema['maxItems']}")
        if "items" in schema:
            for i, item in enumerate(doc):
                out += problems(item, schema["items"], f"{path}[{i}]")
    if isinstance(doc, str):
        if "minLength" in schema and len(doc) < schema["minLength"]:
            out.append(f"{path}: shorter than {schema['minLength']} characters")
        if "maxLength" in schema and len(doc) > schema["maxLength"]:
            out.append(f"{path}: longer than {schema['maxLength']} characters")
        if "pattern" in schema and not re.search(schema["pattern"], doc):
            out.append(f"{path}: {_show(doc)} does not match {schema['pattern']}")
    if _TYPES["number"](doc):
        if "minimum" in schema and doc < schema["minimum"]:
            out.append(f"{path}: {doc} is below the minimum {schema['minimum']}")
        if "maximum" in schema and doc > schema["maximum"]:
            out.append(f"{path}: {doc} is above the maximum {schema['maximum']}")
        if "exclusiveMinimum" in schema and doc <= schema["exclusiveMinimum"]:
            out.append(f"{path}: {doc} must be greater than {schema['exclusiveMinimum']}")
        if "exclusiveMaximum" in schema and doc >= schema["exclusiveMaximum"]:
            out.append(f"{path}: {doc} must be less than {schema['exclusiveMaximum']}")
    return out


def _show(value) -> str:
    text = json.dumps(value)
    return text if len(text) <= 60 else text[:57] + "..."
