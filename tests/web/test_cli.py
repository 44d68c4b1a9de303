"""``robotd --web``: start-up errors, and nothing of the console loaded when it is off."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

from tests.conftest import pick_free_port


def robotd(tmp: Path, *args: str) -> subprocess.CompletedProcess[str]:
    argv = [sys.executable, "-m", "robotd", "--sim", "--log-dir", str(tmp / "logs"),
            "--listen", f"tcp/127.0.0.1:{pick_free_port()}", *args]
    return subprocess.run(argv, capture_output=True, text=True, timeout=60)


def test_a_web_port_in_use_stops_start_up_with_exit_2(tmp_path: Path) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        done = robotd(tmp_path, "--web", f"127.0.0.1:{port}")
    assert done.returncode == 2, done.stderr
    assert f"web console: cannot listen on 127.0.0.1:{port}" in done.stderr


def test_a_bad_web_address_is_a_config_error(tmp_path: Path) -> None:
    done = robotd(tmp_path, "--web", "[::1:80")
    assert done.returncode == 2
    assert "web.listen" in done.stderr and "unclosed '['" in done.stderr and "--web" in done.stderr


def test_the_console_is_not_imported_when_off() -> None:
    code = ("import sys; from robotd.config import Settings; from robotd.frontends import enabled; "
            "from robotd import service; enabled(Settings()); "
            "print(sorted(m for m in sys.modules if m.startswith(('websockets', 'robotd.web'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "[]", out.stderr
