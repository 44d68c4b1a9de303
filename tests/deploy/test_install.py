"""deploy/install.sh into a temporary root: files, idempotence, edited configs, uninstall."""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
INSTALL = REPO / "deploy" / "install.sh"
# Commands that act on the running system: install.sh must not call them under --root.
SYSTEM_TOOLS = ("systemctl", "udevadm", "useradd", "usermod", "groupadd", "userdel")


@pytest.fixture
def spy(tmp_path: Path) -> Path:
    """A PATH directory whose system tools only write down that they were called."""
    bin_dir = tmp_path / "spy-bin"
    bin_dir.mkdir()
    for tool in SYSTEM_TOOLS:
        script = bin_dir / tool
        script.write_text(f'#!/bin/sh\necho "{tool} $*" >> "{tmp_path}/spy.log"\n')
        script.chmod(0o755)
    return bin_dir


def run(*args: str, spy: Path | None = None, env: dict[str, str] | None = None,
        as_user: tuple[str, ...] = ()) -> subprocess.CompletedProcess[str]:
    full_env = dict(os.environ)
    full_env.pop("DESTDIR", None)
    if spy is not None:
        full_env["PATH"] = f"{spy}:{full_env['PATH']}"
    full_env.update(env or {})
    return subprocess.run([*as_user, "bash", str(INSTALL), *args], capture_output=True, text=True,
                          timeout=300, env=full_env, check=False)


def install(root: Path, *args: str, spy: Path | None = None) -> subprocess.CompletedProcess[str]:
    done = run("--root", str(root), "--no-venv", *args, spy=spy)
    assert done.returncode == 0, done.stdout + done.stderr
    return done


def snapshot(root: Path) -> dict[str, tuple[int, str]]:
    """Every path under root: mode, and content hash for files (symlink targets for links)."""
    out = {}
    for p in sorted(root.rglob("*")):
        rel = str(p.relative_to(root))
        if p.is_symlink():
            out[rel] = (0, os.readlink(p))
        elif p.is_file():
            out[rel] = (p.stat().st_mode & 0o7777, hashlib.sha256(p.read_bytes()).hexdigest())
        else:
            out[rel] = (p.stat().st_mode & 0o7777, "dir")
    return out


def test_installs_every_piece_where_the_unit_expects_it(tmp_path: Path, spy: Path) -> None:
    root = tmp_path / "root"
    install(root, spy=spy)
    assert (root / "etc/robotd/robotd.toml").read_text() == \
        (REPO / "deploy/robotd.toml").read_text()
    assert (root / "etc/systemd/system/robotd.service").read_text() == \
        (REPO / "deploy/robotd.service").read_text()
    assert (root / "etc/udev/rules.d/99-robotd.rules").read_text() == \
        (REPO / "deploy/99-robotd.rules").read_text()
    for name in ("robot-mtls.json5", "robot-usrpwd.json5", "users.example.txt"):
        assert (root / "etc/robotd/zenoh" / name).is_file()
    certs_tool = root / "opt/robotd/bin/robotd-make-certs"
    assert certs_tool.stat().st_mode & 0o111
    # on PATH, as the docs type them (robotctl status): links to the robot's own paths
    assert os.readlink(root / "usr/local/bin/robotctl") == "/opt/robotd/venv/bin/robotctl"
    assert os.readlink(root / "usr/local/bin/robotd") == "/opt/robotd/venv/bin/robotd"
    assert os.readlink(root / "usr/local/bin/robotd-make-certs") == \
        "/opt/robotd/bin/robotd-make-certs"
    assert (root / "etc/robotd/certs").is_dir()
    assert (root / "var/lib/robotd/logs").is_dir()
    # The unit's Documentation= link.
    assert (root / "opt/robotd/share/doc/deploy.md").read_text() == \
        (REPO / "docs/deploy.md").read_text()
    # Configs may hold passwords: not world-readable.
    assert (root / "etc/robotd/robotd.toml").stat().st_mode & 0o007 == 0
    assert not (root / "opt/robotd/venv").exists()  # --no-venv
    assert not (tmp_path / "spy.log").exists(), (tmp_path / "spy.log").read_text()


def test_running_it_twice_gives_the_same_result(tmp_path: Path, spy: Path) -> None:
    root = tmp_path / "root"
    install(root, spy=spy)
    first = snapshot(root)
    install(root, spy=spy)
    assert snapshot(root) == first


def test_destdir_is_honoured(tmp_path: Path, spy: Path) -> None:
    root = tmp_path / "staged"
    done = run("--no-venv", spy=spy, env={"DESTDIR": str(root)})
    assert done.returncode == 0, done.stderr
    assert (root / "etc/systemd/system/robotd.service").is_file()
    assert not (tmp_path / "spy.log").exists()


def test_an_edited_config_survives_reinstall_and_uninstall(tmp_path: Path, spy: Path) -> None:
    root = tmp_path / "root"
    install(root, spy=spy)
    config = root / "etc/robotd/robotd.toml"
    edited = config.read_text() + "\n# my robot\n"
    config.write_text(edited)
    again = install(root, spy=spy)
    assert config.read_text() == edited
    assert "kept edited /etc/robotd/robotd.toml" in again.stdout
    assert (root / "etc/robotd/robotd.toml.dist").read_text() == \
        (REPO / "deploy/robotd.toml").read_text()

    (root / "etc/robotd/certs/robot.key").write_text("secret")
    (root / "var/lib/robotd/logs/robotd-1.mcap").write_text("log")
    gone = run("--root", str(root), "--uninstall", spy=spy)
    assert gone.returncode == 0, gone.stderr
    left = {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()}
    assert left == {"etc/robotd/robotd.toml", "etc/robotd/certs/robot.key",
                    "var/lib/robotd/logs/robotd-1.mcap"}
    assert config.read_text() == edited

    purged = run("--root", str(root), "--uninstall", "--purge", spy=spy)
    assert purged.returncode == 0, purged.stderr
    assert "left in place" not in purged.stdout  # it said so, then removed them
    assert not [p for p in root.rglob("*") if p.is_file()]
    assert not (root / "etc/robotd").exists()
    assert not (root / "var/lib/robotd").exists()
    assert not (tmp_path / "spy.log").exists()


def test_an_unedited_config_is_upgraded_and_removed(tmp_path: Path, spy: Path) -> None:
    root = tmp_path / "root"
    install(root, spy=spy)
    config = root / "etc/robotd/zenoh/robot-mtls.json5"
    pristine = root / "opt/robotd/share/pristine.sha256"
    # As if an older release had shipped this text: the installed copy matches its record.
    config.write_text("{ /* older */ }\n")
    digest = hashlib.sha256(config.read_bytes()).hexdigest()
    lines = [f"{digest}  /etc/robotd/zenoh/robot-mtls.json5" if "robot-mtls" in line else line
             for line in pristine.read_text().splitlines()]
    pristine.write_text("\n".join(lines) + "\n")
    install(root, spy=spy)
    assert config.read_text() == (REPO / "deploy/zenoh/robot-mtls.json5").read_text()
    assert not config.with_suffix(".json5.dist").exists()
    assert run("--root", str(root), "--uninstall", spy=spy).returncode == 0
    assert not config.exists()
    assert not (root / "etc/robotd").exists()


@pytest.mark.parametrize(
    ("args", "code", "message"),
    [
        (["--frobnicate"], 2, "unknown argument '--frobnicate'"),
        (["--root"], 2, "--root needs a directory"),
        (["--root", "ROOT", "--purge"], 1, "--purge only goes with --uninstall"),
        (["--root="], 1, "--root must not be empty"),
    ],
)
def test_bad_arguments_are_refused(tmp_path: Path, spy: Path, args: list[str], code: int,
                                   message: str) -> None:
    done = run(*[a.replace("ROOT", str(tmp_path / "r")) for a in args], spy=spy)
    assert done.returncode == code
    assert message in done.stderr
    assert not (tmp_path / "r").exists()
    assert not (tmp_path / "spy.log").exists()


def test_the_real_root_needs_root() -> None:
    if os.geteuid() != 0:
        done = run("--no-venv")
    else:
        # Root (as in CI) runs it as nobody: what an ordinary user would see. Nobody may not
        # reach the checkout (a clone in a 0700 directory): a readable copy of the script.
        nobody = ("setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", "--")
        with tempfile.TemporaryDirectory() as tmp:
            copy = Path(tmp) / "deploy" / "install.sh"
            copy.parent.mkdir()
            shutil.copy(INSTALL, copy)
            for path in (Path(tmp), copy.parent, copy):
                path.chmod(0o755)
            done = subprocess.run([*nobody, "bash", str(copy), "--no-venv"],
                                  capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 1, done.stderr
    assert "needs root" in done.stderr


@pytest.mark.slow
@pytest.mark.timeout(900)  # pip downloads and installs every dependency into a fresh venv
def test_full_install_gives_a_robotd_that_runs(tmp_path: Path, spy: Path) -> None:
    """The one test with the venv: pip installs the checkout and its dependencies."""
    root = tmp_path / "root"
    done = run("--root", str(root), spy=spy)
    assert done.returncode == 0, done.stdout + done.stderr
    robotd = root / "opt/robotd/venv/bin/robotd"
    helped = subprocess.run([str(robotd), "--help"], capture_output=True, text=True,
                            timeout=60, check=False)
    assert helped.returncode == 0, helped.stderr
    assert "--sim" in helped.stdout
    imported = subprocess.run(
        [str(root / "opt/robotd/venv/bin/python"), "-c",
         "import robotd, zenoh, numpy, serial, mcap, pydantic; print(robotd.__file__)"],
        capture_output=True, text=True, timeout=60, check=False)
    assert imported.returncode == 0, imported.stderr
    # Not the checkout's editable install: a copy inside the venv.
    assert imported.stdout.startswith(str(root / "opt/robotd/venv"))
    assert not (tmp_path / "spy.log").exists()
