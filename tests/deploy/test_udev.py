"""deploy/99-robotd.rules: parsed here, and run by the real udev on a fake board.

udev 252 (Debian 12) has no `udevadm verify` (253+). What it has is `udevadm test`, which
needs a device in /sys: udev_sandbox.sh builds one (a USB device with a ttyACM0 child) on a
tmpfs /sys inside a private mount namespace, so udev really matches ATTRS{idVendor} and
friends and nothing on the host changes. That needs root, `unshare` and udev installed;
otherwise those tests skip and the parser below still checks every line.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from tests.conftest import unavailable

REPO = Path(__file__).resolve().parents[2]
RULES = REPO / "deploy" / "99-robotd.rules"
SANDBOX = Path(__file__).with_name("udev_sandbox.sh")
BOARDS = [("2341", "0043"), ("2341", "0001"), ("2a03", "0043"), ("2341", "0243"),
          ("1a86", "7523")]

# Keys this rule file may use, and the operators each allows (udev(7)).
MATCH_OPS = ("==", "!=")
ASSIGN_OPS = ("=", "+=", "-=", ":=")
KEYS: dict[str, tuple[str, ...]] = {
    "ACTION": MATCH_OPS, "SUBSYSTEM": MATCH_OPS, "KERNEL": MATCH_OPS,
    "ATTRS{idVendor}": MATCH_OPS, "ATTRS{idProduct}": MATCH_OPS, "ATTRS{serial}": MATCH_OPS,
    "SYMLINK": ASSIGN_OPS, "GROUP": ASSIGN_OPS, "MODE": ASSIGN_OPS,
    "ENV{ID_MM_DEVICE_IGNORE}": ASSIGN_OPS, "GOTO": ("=",), "LABEL": ("=",),
}
PAIR = re.compile(r'\s*([A-Z_]+(?:\{[A-Za-z0-9_]+\})?)\s*(==|!=|\+=|-=|:=|=)\s*"([^"]*)"\s*')


def parse_rules(text: str) -> list[list[tuple[str, str, str]]]:
    """Each rule line as (key, operator, value) triples; ValueError names the bad line."""
    rules = []
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        pairs, pos = [], 0
        while pos < len(line):
            m = PAIR.match(line, pos)
            if m is None:
                raise ValueError(f"line {n}: cannot parse at {line[pos:]!r}")
            key, op, value = m.groups()
            if key not in KEYS:
                raise ValueError(f"line {n}: unknown key {key}")
            if op not in KEYS[key]:
                raise ValueError(f"line {n}: {key} does not take {op}")
            pairs.append((key, op, value))
            pos = m.end()
            if pos < len(line):
                if line[pos] != ",":
                    raise ValueError(f"line {n}: expected ',' at {line[pos:]!r}")
                pos += 1
        rules.append(pairs)
    return rules


def test_every_line_parses_and_every_goto_has_its_label() -> None:
    rules = parse_rules(RULES.read_text())
    gotos = {v for rule in rules for k, _, v in rule if k == "GOTO"}
    labels = [v for rule in rules for k, _, v in rule if k == "LABEL"]
    assert len(labels) == len(set(labels))
    assert gotos == set(labels)


def test_all_supported_boards_get_the_link() -> None:
    rules = parse_rules(RULES.read_text())
    boards = {(dict((k, v) for k, _, v in r)["ATTRS{idVendor}"],
               dict((k, v) for k, _, v in r)["ATTRS{idProduct}"])
              for r in rules if any(k == "ATTRS{idVendor}" for k, _, _ in r)}
    assert boards == set(BOARDS)
    assign = next(r for r in rules if any(k == "SYMLINK" for k, _, _ in r))
    assert ("SYMLINK", "+=", "robot-base") in assign
    assert ("GROUP", "=", "dialout") in assign
    assert ("MODE", "=", "0660") in assign


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('SUBSYSTEM=="tty", SYMLNK+="x"', "line 1: unknown key SYMLNK"),
        ('SUBSYSTEM=="tty" GROUP="dialout"', "line 1: expected ','"),
        ('# ok\nGROUP=="dialout"', "line 2: GROUP does not take =="),
        ("MODE=0660", "line 1: cannot parse"),
    ],
)
def test_parser_rejects_broken_rules(text: str, message: str) -> None:
    with pytest.raises(ValueError, match=re.escape(message)):
        parse_rules(text)


def sandboxed_udev(rules: Path, vid: str, pid: str) -> str:
    if os.geteuid() != 0:
        unavailable("udevadm test in a private mount namespace needs root")
    for tool in ("udevadm", "unshare"):
        if shutil.which(tool) is None:
            unavailable(f"{tool} not installed", "apt install udev util-linux")
    done = subprocess.run(["unshare", "-m", "--propagation", "private", "sh", str(SANDBOX),
                           str(rules), vid, pid],
                          capture_output=True, text=True, timeout=60, check=False)
    out = done.stdout + done.stderr
    if "unshare failed" in out or ("mount: " in out and "permission denied" in out.lower()):
        unavailable(f"no private mount namespace here: {out.strip()[:200]}")
    assert done.returncode == 0, out
    return out


@pytest.mark.parametrize(("vid", "pid"), BOARDS)
def test_udev_links_the_board(vid: str, pid: str) -> None:
    out = sandboxed_udev(RULES, vid, pid)
    assert "DEVLINKS=/dev/robot-base" in out.splitlines()
    assert "ID_MM_DEVICE_IGNORE=1" in out.splitlines()
    assert re.search(r"99-robotd\.rules:\d+ MODE 0660", out)
    assert re.search(r"99-robotd\.rules:\d+ GROUP \d+", out)
    assert "Invalid" not in out


def test_udev_leaves_other_serial_devices_alone() -> None:
    out = sandboxed_udev(RULES, "0403", "6001")  # an FTDI adapter: not our board
    assert "robot-base" not in out
    assert "ID_MM_DEVICE_IGNORE" not in out


def test_udev_reports_a_broken_rule(tmp_path: Path) -> None:
    """The sandbox sees udev's own parse errors, so the clean runs above mean something."""
    bad = tmp_path / "bad.rules"
    bad.write_text(RULES.read_text().replace('SYMLINK+="robot-base"', 'SYMLNK+="robot-base"'))
    out = sandboxed_udev(bad, "2341", "0043")
    assert "Invalid key 'SYMLNK'" in out
    assert "robot-base" not in out.split("DEVPATH=")[-1]
