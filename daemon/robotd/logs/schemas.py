"""The JSON Schemas of the log's topics, as ``schemas/generate.py`` wrote them from the models.

``log_schemas.json`` beside this module is generated from :func:`robotd.contract.log_schemas`
(the payload models) with the rest of ``schemas/``, and the drift test fails when the two
differ. The daemon reads the file instead of generating the schemas at every start: generating
them took ~16 ms of the writer thread and left ~0.4 MB of pydantic's schema machinery
resident, and the daemon needs the output models for nothing else.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

LOG_SCHEMAS_FILE = Path(__file__).with_name("log_schemas.json")


def render(schemas: dict[str, tuple[str, dict[str, Any]]]) -> str:
    """The file's text for ``schemas`` (topic -> (schema name, JSON Schema)), in their order."""
    return json.dumps({topic: [name, schema] for topic, (name, schema) in schemas.items()},
                      indent=1, ensure_ascii=False) + "\n"


def log_schemas() -> dict[str, tuple[str, dict[str, Any]]]:
    """MCAP topic -> (schema name, JSON Schema), the shape the MCAP sink takes."""
    raw = json.loads(LOG_SCHEMAS_FILE.read_text(encoding="utf-8"))
    return {topic: (name, schema) for topic, (name, schema) in raw.items()}
