"""JSON Schema files of the wire models: `python -m atp_client.schema [DIR]` writes DIR/<name>.json
(default docs/schemas). tests/test_wire_schema.py fails when the files are stale."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from atp_client.wire import SCHEMA_MODELS, WIRE_VERSION


def schemas() -> dict[str, str]:
    """file name -> file text, for every wire model."""
    out = {}
    for name, model in SCHEMA_MODELS.items():
        mode = "validation" if name.endswith("_query") else "serialization"
        schema = model.model_json_schema(mode=mode)
        schema["$id"] = f"atp/wire/v{WIRE_VERSION}/{name}.json"
        schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
        out[f"{name}.json"] = json.dumps(schema, indent=2, sort_keys=True) + "\n"
    return out


def write(folder: Path) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for fname, text in schemas().items():
        p = folder / fname
        p.write_text(text)
        paths.append(p)
    return paths


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    folder = Path(argv[0]) if argv else Path("docs/schemas")
    for p in write(folder):
        print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
