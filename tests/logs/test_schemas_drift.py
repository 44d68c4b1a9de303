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
    log_file = tmp_path / "log_schemas.json"
    gen.write(tmp_path / "json", log_file)
    assert gen.drift(tmp_path / "json", log_file) == []
    (tmp_path / "json/Odom.json").write_text("{}\n")
    (tmp_path / "json/Old.json").write_text("{}\n")
    (tmp_path / "json/Goal.json").unlink()
    log_file.write_text(log_file.read_text().replace("odom", "odometry"))
    assert gen.drift(tmp_path / "json", log_file) == [
        "missing: Goal.json", "stale (no model): Old.json", "differs: Odom.json",
        "differs: log_schemas.json",
    ]
    log_file.unlink()
    assert gen.drift(tmp_path / "json", log_file)[-1] == "missing: log_schemas.json"


def test_the_daemon_logs_the_schemas_the_models_give() -> None:
    from robotd.contract import log_schemas as from_models
    from robotd.logs.schemas import log_schemas as from_file

    assert from_file() == from_models()
    assert list(from_file()) == list(from_models())  # same topics, same order


def test_check_mode_exit_code(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    gen = load_generator()
    out, log_file = tmp_path / "json", tmp_path / "log_schemas.json"
    monkeypatch.setattr(gen, "OUT_DIR", out)
    monkeypatch.setattr(gen.drift, "__defaults__", (out, log_file))
    assert gen.main(["--check"]) == 1
    gen.write(out, log_file)
    assert gen.main(["--check"]) == 0


def test_the_daemon_imports_no_output_model() -> None:
    import subprocess
    import sys

    check = ("import sys, robotd.main, robotd.service, robotd.startup, robotd.sim\n"
             "import robotd.foxglove.server, robotd.web.server, robotd.ros2.bridge\n"
             "from robotd.logs.schemas import log_schemas\n"
             "assert log_schemas()['/odom'][0] == 'robotd.Odom'\n"
             "assert 'robotd.output_messages' not in sys.modules, 'output models imported'\n")
    run = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True,
                         timeout=60)
    assert run.returncode == 0, run.stderr
