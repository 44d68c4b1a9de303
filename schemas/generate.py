#!/usr/bin/env python3
"""Write the JSON Schemas of every bus/log payload into schemas/json/, and the log's for the daemon.

Sources: ``robotd.contract.json_schemas()`` (the pydantic models: ``<Model>.json``) and the
Foxglove schemas the logger uses (``foxglove.<Name>.json``). ``robotd.contract.log_schemas()``
goes to ``daemon/robotd/logs/log_schemas.json``, which the daemon writes into its logs (it does
not import the output models). The files are checked in; ``tests/logs/test_schemas_drift.py``
fails when they differ from the models.

    python schemas/generate.py           # rewrite schemas/json/
    python schemas/generate.py --check   # exit 1 and list what differs, write nothing
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

OUT_DIR = Path(__file__).resolve().parent / "json"
LOG_FILE = Path(__file__).resolve().parents[1] / "daemon/robotd/logs/log_schemas.json"


def _render(schema: dict[str, Any]) -> str:
    return json.dumps(schema, indent=2, sort_keys=True, ensure_ascii=False) + "\n"


def build() -> dict[str, str]:
    """File name -> file content, for every schema."""
    from robotd.contract import json_schemas
    from robotd.foxglove import FOXGLOVE_SCHEMAS

    files = {f"{name}.json": _render(schema) for name, schema in json_schemas().items()}
    for name, schema in FOXGLOVE_SCHEMAS.values():
        files[f"{name}.json"] = _render(schema)
    return dict(sorted(files.items()))


def build_log_schemas() -> str:
    """The daemon's log_schemas.json."""
    from robotd.contract import log_schemas
    from robotd.logs.schemas import render

    return render(log_schemas())


def drift(out_dir: Path = OUT_DIR, log_file: Path = LOG_FILE) -> list[str]:
    """What differs between the checked-in files and the models (empty: nothing)."""
    wanted = build()
    present = {p.name for p in out_dir.glob("*.json")} if out_dir.is_dir() else set()
    problems = [f"missing: {name}" for name in sorted(wanted.keys() - present)]
    problems += [f"stale (no model): {name}" for name in sorted(present - wanted.keys())]
    problems += [
        f"differs: {name}"
        for name in sorted(wanted.keys() & present)
        if (out_dir / name).read_text(encoding="utf-8") != wanted[name]
    ]
    if not log_file.is_file():
        problems.append(f"missing: {log_file.name}")
    elif log_file.read_text(encoding="utf-8") != build_log_schemas():
        problems.append(f"differs: {log_file.name}")
    return problems


def write(out_dir: Path = OUT_DIR, log_file: Path = LOG_FILE) -> list[str]:
    out_dir.mkdir(parents=True, exist_ok=True)
    log_file.write_text(build_log_schemas(), encoding="utf-8")
    wanted = build()
    for stale in sorted({p.name for p in out_dir.glob("*.json")} - wanted.keys()):
        (out_dir / stale).unlink()
    for name, text in wanted.items():
        (out_dir / name).write_text(text, encoding="utf-8")
    return list(wanted)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only report drift (exit 1)")
    args = parser.parse_args(argv)
    if args.check:
        problems = drift()
        for p in problems:
            print(f"schemas/json: {p}", file=sys.stderr)
        if problems:
            print("run: python schemas/generate.py", file=sys.stderr)
        return 1 if problems else 0
    names = write()
    print(f"wrote {len(names)} schemas to {OUT_DIR}, and {LOG_FILE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
