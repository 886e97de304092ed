"""Every message class by schema name, and the JSON Schema export behind ``flsight schema``."""

from __future__ import annotations

import json
from pathlib import Path

from .base import Message
from .fields import field_order, nested_models
from .health import Health
from .keys import SCHEMA_OF
from .mapping import MapGrid, MapPoints

# every schema on a data topic, plus health and the replies of queryables
MESSAGES: dict[str, type[Message]] = {
    cls.SCHEMA: cls for cls in [*SCHEMA_OF.values(), Health, MapPoints, MapGrid]
}


def schema_document(cls) -> dict:
    """The JSON Schema of ``cls`` as clients get it (``flsight schema``, and each channel of a recording):
    pydantic's, plus the message's version and encoding, and the field order of the positional msgpack
    body (``x-flsight-field-order``, on the message and on each nested model's ``$defs`` entry): the
    body is positional (schemas/codec.py, layout 2), which the sorted "properties" do not give."""
    schema = cls.model_json_schema(by_alias=True)
    schema["x-flsight-version"] = cls.VERSION
    schema["x-flsight-encoding"] = f"application/msgpack;{cls.SCHEMA}/{cls.VERSION}"
    schema["x-flsight-body"] = (
        "msgpack array of the field values in x-flsight-field-order (nested models likewise, numpy "
        "arrays as [dtype, shape, offset] into the payload's blob); see schemas/codec.py"
    )
    schema["x-flsight-field-order"] = field_order(cls)
    defs = schema.get("$defs", {})
    for sub in nested_models(cls)[1:]:
        if sub.__name__ in defs:
            defs[sub.__name__]["x-flsight-field-order"] = field_order(sub)
    return schema


def write_json_schemas(out_dir: str | Path) -> list[Path]:
    """Write ``<schema>.v<version>.json`` for every message; returns the paths written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, cls in sorted(MESSAGES.items()):
        schema = {"$id": f"{name}/{cls.VERSION}", **schema_document(cls)}
        path = out / f"{name}.v{cls.VERSION}.json"
        path.write_text(json.dumps(schema, indent=2, sort_keys=True) + "\n")
        written.append(path)
    return written
