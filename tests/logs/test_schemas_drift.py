"""The checked-in schemas/json/ files are what schemas/generate.py makes from the models."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[2]


def load_generator() -> ModuleType:
    spec = importlib.util.spec_from_file_location("schemas_generate", ROOT / "schemas/generate.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_checked_in_schemas_match_models() -> None:
    problems = load_generator().drift()
    assert problems == [], "schemas/json is out of date, run `python schemas/generate.py`"


def test_every_model_and_foxglove_schema_is_generated() -> None:
    from robotd.contract import json_schemas
    from robotd.foxglove import FOXGLOVE_SCHEMAS

    names = set(load_generator().build())
    assert {f"{m}.json" for m in json_schemas()} <= names
    assert {f"{n}.json" for n, _ in FOXGLOVE_SCHEMAS.values()} <= names
    for name in names:  # and each is a JSON Schema object
        assert isinstance(json.loads((ROOT / "schemas/json" / name).read_text()), dict)


def test_drift_is_detected(tmp_path: Path) -> None:
    gen = load_generator()
    gen.write(tmp_path)
    assert gen.drift(tmp_path) == []
    (tmp_path / "Odom.json").write_text("{}\n")
    (tmp_path / "Old.json").write_text("{}\n")
    (tmp_path / "Goal.json").unlink()
    assert gen.drift(tmp_path) == [
        "missing: Goal.json", "stale (no model): Old.json", "differs: Odom.json"
    ]


def test_check_mode_exit_code(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    gen = load_generator()
    monkeypatch.setattr(gen, "OUT_DIR", tmp_path)
    monkeypatch.setattr(gen.drift, "__defaults__", (tmp_path,))
    assert gen.main(["--check"]) == 1
    gen.write(tmp_path)
    assert gen.main(["--check"]) == 0
