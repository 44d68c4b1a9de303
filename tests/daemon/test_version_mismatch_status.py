"""A device speaking another serial protocol version: the status names its firmware (it had
said `firmware None` while the link's reason named it), and `robotctl status` says what to
reflash."""

from __future__ import annotations

from pathlib import Path

from robotd.output_messages import Status
from robotd.protocol import PROTOCOL_VERSION
from robotd.sim import SimBase
from robotd.sim.device import FIRMWARE_VERSION
from tests.daemon_harness import wait_for

from .harness import running_daemon


def test_status_names_the_firmware_of_an_incompatible_device(tmp_path: Path) -> None:
    other = PROTOCOL_VERSION + 1
    firmware = ".".join(map(str, FIRMWARE_VERSION))
    base = SimBase(link_path=tmp_path / "robot-base", protocol_version=other).start()
    try:
        with running_daemon(tmp_path, base.path, link_up=False) as (daemon, client):
            def mismatched() -> dict | None:
                status = client.rec["status"].latest()
                return status if status and status["link"]["compatible"] is False else None

            status = wait_for(mismatched, 10.0, what="a status of the mismatch")
            Status.model_validate(status)
            assert f"speaks serial protocol version {other}" in status["link"]["reason"]
            assert status["link"]["state"] != "up"
            assert status["firmware"] == status["link"]["firmware"] == firmware
            assert status["link"]["protocol"] == other
            shown = daemon.ctl("status")
    finally:
        base.close()
    assert shown.returncode == 0, shown.stderr
    assert f"firmware  {firmware} (protocol {other}: incompatible)" in shown.stdout.splitlines()
