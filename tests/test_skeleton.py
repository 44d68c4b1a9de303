"""The distribution is installed with both console entry points importable."""

import importlib.metadata

import robotd
from robotctl.cli import build_parser


def test_version_matches_distribution() -> None:
    assert importlib.metadata.version("robotd") == robotd.__version__


def test_console_scripts_declared() -> None:
    eps = {ep.name: ep.value for ep in importlib.metadata.entry_points(group="console_scripts")}
    assert eps["robotd"] == "robotd.launch:main"
    assert eps["robotctl"] == "robotctl.cli:main"
    assert build_parser().prog == "robotctl"


def test_the_launcher_imports_with_the_collector_paused_then_runs_the_daemon(monkeypatch) -> None:
    import gc

    import robotd.main
    from robotd import launch

    seen: list[bool] = []

    def fake_main() -> int:
        seen.append(gc.isenabled())
        return 7

    monkeypatch.setattr(robotd.main, "main", fake_main)
    try:
        assert launch.main() == 7
        assert seen == [True]  # the daemon itself runs with the collector on
        assert gc.get_freeze_count() > 0  # what the import built is out of later collections
    finally:
        gc.unfreeze()
        gc.enable()


LAUNCH_CHECK = """
import gc, sys
seen = {}
class Spy:
    def find_spec(self, name, path=None, target=None):
        if name in ("asyncio", "pydantic.main", "robotd.main"):
            seen[name] = gc.isenabled()
        return None
sys.meta_path.insert(0, Spy())
from robotd import launch
sys.argv = ["robotd", "--version"]
try:
    launch.main()
except SystemExit:
    pass
import asyncio.base_events
print(seen, gc.isenabled(), gc.get_freeze_count() > 0)
print("ssl" in sys.modules, asyncio.base_events.ssl)
import ssl
print(ssl.PROTOCOL_TLS_CLIENT is not None)
"""


def test_the_launcher_pauses_the_collector_only_for_the_daemons_own_import_and_skips_tls(
) -> None:
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", LAUNCH_CHECK], capture_output=True, text=True,
                         timeout=60, check=True)
    seen = "{'asyncio': True, 'pydantic.main': True, 'robotd.main': False}"
    lines = out.stdout.splitlines()
    assert lines[-3] == f"{seen} True True", out.stdout + out.stderr
    # asyncio went without TLS and the daemon's import brought no ssl (1.3 MB of RSS); a
    # bridge importing it afterwards still gets it
    assert lines[-2:] == ["False None", "True"], out.stdout + out.stderr


def test_python_dash_m_robotd_is_the_launcher() -> None:
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "robotd", "--version"], capture_output=True,
                         text=True, timeout=60, check=True)
    assert out.stdout.strip() == f"robotd {robotd.__version__}"
