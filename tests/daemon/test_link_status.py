"""The sampling period a device runs, as the daemon's status says it."""

from __future__ import annotations

from pathlib import Path

from tests.daemon_harness import running_robotd, wait_for


def test_status_gives_the_period_the_device_acknowledged(tmp_path: Path) -> None:
    """With `[serial] telemetry_period_ms = 25` the status said "telemetry every 20 ms" (the
    simulated firmware's Hello) and nothing gave the 25 ms in force."""
    config = tmp_path / "robotd.toml"
    config.write_text("[serial]\ntelemetry_period_ms = 25\nwatchdog_ms = 400\n")
    with running_robotd(tmp_path, "--config", str(config)) as robotd:
        link = wait_for(lambda: (got := robotd.status()["link"])["telemetry_period_ms"] == 25
                        and got, timeout=10, step=0.2)
        assert link["watchdog_ms"] == 400
        assert "asking 25 ms" in link["reason"]
        shown = robotd.ctl("status")
        assert "every 25 ms" in shown.stdout, shown.stdout
