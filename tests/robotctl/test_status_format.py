"""`robotctl status`'s lines (format_status): what an operator must read there, not only in
`status --json`."""

from __future__ import annotations

from typing import Any

from robotctl.cmd_live import format_status

LOCK = ("no wiring check has passed on /dev/ttyACM0 with this wiring: run robotctl check "
        "(safety.require_wiring_check)")


def _line(lines: list[str], head: str) -> str:
    (line,) = [line for line in lines if line.startswith(head)]
    return line


def _link(state: str = "up", **extra: Any) -> dict[str, Any]:
    return {"state": state, "port": "/dev/ttyACM0", "reason": "why", "batches": False, **extra}


def test_status_says_the_motion_lock() -> None:
    """With safety.require_wiring_check and no check passed, status said `mode idle`, link up,
    log ok, and nothing of why every cmd_vel was refused."""
    lines = format_status("bot", {"mode": "idle", "link": _link(), "motion_lock": LOCK}, None)
    assert f"motion    LOCKED: {LOCK}" in lines
    quiet = format_status("bot", {"mode": "idle", "link": _link(), "motion_lock": None}, None)
    assert not [line for line in quiet if line.startswith("motion")]


def test_a_log_that_is_off_says_why_not_the_file_left_behind() -> None:
    """After a full disk it said `log off .../robotd-...Z.mcap.active dropped 39`: no reason,
    and the abandoned file named as if it were written."""
    log = {"state": "off", "file": "logs/robotd-20261213T063940Z.mcap.active", "dropped": 39,
           "error": "writing robotd-20261213T063940Z.mcap.active: No space left on device"}
    line = _line(format_status("bot", {"mode": "idle", "log": log}, None), "log ")
    assert line == ("log       off: writing robotd-20261213T063940Z.mcap.active: No space left "
                    "on device; dropped 39")
    ok = {"state": "ok", "file": "logs/robotd-20261213T063940Z.mcap.active", "dropped": 0,
          "error": None}
    line = _line(format_status("bot", {"mode": "idle", "log": ok}, None), "log ")
    assert line == "log       ok logs/robotd-20261213T063940Z.mcap.active dropped 0"
    disabled = {"state": "disabled", "file": None, "dropped": 0, "error": None}
    line = _line(format_status("bot", {"mode": "idle", "log": disabled}, None), "log ")
    assert line.startswith("log       disabled") and "None" not in line


def test_no_telemetry_mode_while_the_link_is_down() -> None:
    """A down link still said `telemetry one frame per sample`; its firmware is the last seen."""
    for state in ("down", "connecting"):
        status = {"mode": "link_down", "firmware": "1.1.0", "link": _link(state, firmware="1.1.0")}
        line = _line(format_status("bot", status, None), "firmware")
        assert "telemetry" not in line
        assert line == "firmware  1.1.0 (last seen)"
    never = {"mode": "link_down", "firmware": None, "link": _link("down", firmware=None)}
    assert "None" not in _line(format_status("bot", never, None), "firmware")
    up = {"mode": "idle", "firmware": "1.1.0", "link": _link("up", firmware="1.1.0",
                                                             protocol=1, compatible=True)}
    assert (_line(format_status("bot", up, None), "firmware")
            == "firmware  1.1.0  telemetry one frame per sample")


def test_a_version_mismatch_names_the_firmware_and_its_protocol() -> None:
    """The person who must reflash saw `firmware None`."""
    status = {"mode": "link_down", "firmware": "1.1.0",
              "link": _link("down", firmware="1.1.0", protocol=2, compatible=False)}
    line = _line(format_status("bot", status, None), "firmware")
    assert line == "firmware  1.1.0 (protocol 2: incompatible)"


def test_the_period_in_force_is_shown() -> None:
    """Nothing said which sampling period the device ran (the link's reason gave the Hello's
    default, 20 ms, while the configured 25 ms was in force)."""
    status = {"mode": "idle", "firmware": "1.1.0",
              "link": _link(batches=True, telemetry_period_ms=25, watchdog_ms=400)}
    assert (_line(format_status("bot", status, None), "firmware")
            == "firmware  1.1.0  telemetry one batch per tick, every 25 ms")
