"""The link path takes over only a simulated base's own dead link, and a start sweeps the
directories a killed ``robotd --sim`` left behind (never a live one's)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from robotctl.cli import main
from robotd.sim import SimBase
from robotd.sim.pty_support import pty_link_state, sweep_stale_sim_dirs

_HOLDER = """
import os, sys, time
m, s = os.openpty()
os.symlink(os.ttyname(s), sys.argv[1])
print("ready", flush=True)
sys.stdin.read()
"""


def _gone_pty() -> str:
    """A /dev/pts/N that does not exist."""
    n = 4000
    while os.path.exists(f"/dev/pts/{n}"):
        n += 1
    return f"/dev/pts/{n}"


@pytest.fixture
def held_link(tmp_path: Path) -> Iterator[Path]:
    """A link to a pty that another process (a live base, a socat) holds open."""
    link = tmp_path / "held" / "robot-base"
    link.parent.mkdir()
    proc = subprocess.Popen([sys.executable, "-c", _HOLDER, str(link)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline() == "ready\n"
        yield link
    finally:
        assert proc.stdin is not None
        proc.stdin.close()
        proc.wait(timeout=30)


def test_a_symlink_to_another_device_is_refused_and_kept(tmp_path: Path) -> None:
    """udev's /dev/robot-base -> ttyACM0 had been re-pointed at the pty and deleted at close."""
    link = tmp_path / "robot-base"
    os.symlink("/dev/null", link)
    with pytest.raises(FileExistsError, match="is a symlink to /dev/null, not a simulated "
                       "base's: refusing to replace it"):
        SimBase(link_path=link).start()
    assert os.readlink(link) == "/dev/null"


def test_robotctl_sim_refuses_it_naming_the_target(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    link = tmp_path / "robot-base"
    os.symlink("/dev/null", link)
    assert main(["sim", "--link", str(link)]) == 1
    assert "is a symlink to /dev/null, not a simulated base's" in capsys.readouterr().err
    assert os.readlink(link) == "/dev/null"


def test_a_dead_bases_link_is_replaced(tmp_path: Path) -> None:
    link = tmp_path / "robot-base"
    os.symlink(_gone_pty(), link)
    assert pty_link_state(link) == "gone"
    with SimBase(link_path=link) as sim:
        assert os.readlink(link) == sim.pty_path
    assert not os.path.lexists(link)


def test_a_live_base_in_another_process_keeps_its_link(held_link: Path) -> None:
    target = os.readlink(held_link)
    assert pty_link_state(held_link) == "held"
    with pytest.raises(FileExistsError, match="a pty another process has open"):
        SimBase(link_path=held_link).start()
    assert os.readlink(held_link) == target


def test_a_link_older_than_its_pty_is_a_dead_bases(held_link: Path) -> None:
    """The number was given to a later pty (a terminal's): the link's base has gone."""
    hour_ago = time.time() - 3600
    os.utime(held_link, (hour_ago, hour_ago), follow_symlinks=False)
    assert pty_link_state(held_link) == "reused"


# ------------------------------------------------------------------ stale directories

def _sim_dir(root: Path, name: str, target: str | None, *extra: str) -> Path:
    d = root / f"robotd-sim-{name}"
    d.mkdir()
    if target is not None:
        os.symlink(target, d / "robot-base")
    for f in extra:
        (d / f).write_text("")
    return d


def test_a_start_sweeps_what_killed_daemons_left_and_only_that(
        tmp_path: Path, held_link: Path) -> None:
    """251 robotd-sim-* directories had piled up in /tmp, each a link to a gone pty."""
    root = tmp_path / "tmp"
    root.mkdir()
    dead = [_sim_dir(root, f"dead{k}", _gone_pty()) for k in range(3)]
    kept = [
        _sim_dir(root, "live", os.readlink(held_link)),  # another process's live base
        _sim_dir(root, "other", "/dev/null"),
        _sim_dir(root, "notes", _gone_pty(), "notes.txt"),  # something else in it
        _sim_dir(root, "empty", None),
    ]
    unrelated = root / "other-dir"
    unrelated.mkdir()
    os.symlink(_gone_pty(), unrelated / "robot-base")
    mine = root / "robotd-sim-mine"
    mine.mkdir()
    with SimBase(link_path=mine / "robot-base") as sim:
        assert not any(d.exists() for d in dead)
        assert all(d.exists() for d in kept) and unrelated.exists()
        # the live base in this process is not swept by the next one
        assert sweep_stale_sim_dirs(root / "robotd-sim-next" / "robot-base") == []
        assert os.readlink(mine / "robot-base") == sim.pty_path


def test_a_link_outside_a_robotd_sim_directory_sweeps_nothing(tmp_path: Path) -> None:
    stale = _sim_dir(tmp_path, "x", _gone_pty())
    with SimBase(link_path=tmp_path / "robot-base"):
        assert stale.exists()
