"""The log directory's disk budget on a real small disk (an 8 MiB tmpfs): the oldest logs go
first, each with an event; a full disk turns logging off, freed space turns it back on; the
control loop never stops (odom ticks without a gap)."""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
from mcap.writer import CompressionType, Writer

from robotd.logs.budget import Budget, enforce, finished_logs
from robotd.logs.salvage import salvage
from tests.daemon.harness import running_daemon
from tests.daemon_harness import wait_for

MiB = 2**20


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    disk = tmp_path / "logs"
    disk.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=8m", "tmpfs", str(disk)], check=True)
    try:
        yield disk
    finally:
        subprocess.run(["umount", "-l", str(disk)], check=True)


def old_log(directory: Path, stamp: str, size: int) -> Path:
    """A finished log of about `size` bytes (incompressible)."""
    path = directory / f"robotd-{stamp}.mcap"
    with path.open("wb") as f:
        w = Writer(f, compression=CompressionType.NONE)
        w.start()
        channel = w.register_channel("/blob", "octet-stream", 0)
        w.add_message(channel, log_time=1, data=os.urandom(size), publish_time=1)
        w.finish()
    return path


def test_enforce_deletes_oldest_first_never_others(tmp_path: Path) -> None:
    logs = [old_log(tmp_path, f"2020010{d}T000000Z", 100_000) for d in (3, 1, 2)]
    other = tmp_path / "notes.mcap"
    other.write_bytes(b"x" * 100_000)
    active = tmp_path / "robotd-20200104T000000Z.mcap.active"
    active.write_bytes(b"y" * 100_000)
    gone: list[str] = []
    usage = enforce(tmp_path, Budget(250_000, 0), on_delete=lambda p, n: gone.append(p.name))
    assert gone == [logs[1].name, logs[2].name]  # 01 then 02: by the time in the name
    assert [p.name for p in finished_logs(tmp_path)] == [logs[0].name]
    assert other.exists() and active.exists() and usage.within(Budget(250_000, 0))
    assert enforce(tmp_path, Budget(1, 0), keep_prefixes=("robotd-20200103",)).deleted == ()


def test_free_space_no_deletion_can_bring_back_deletes_no_log(tmp_path: Path) -> None:
    """Something else filled the disk: every log had gone for free space deleting them could
    never reach, the crash log salvaged at start-up included; the total still holds."""
    logs = [old_log(tmp_path, f"2020010{d}T000000Z", 100_000) for d in (1, 2, 3)]
    unreachable = shutil.disk_usage(tmp_path).free + 10 * 2**30
    usage = enforce(tmp_path, Budget(10**9, unreachable))
    assert usage.deleted == () and all(p.exists() for p in logs)
    assert not usage.within(Budget(10**9, unreachable))  # logging goes off, the logs stay
    # and it is said so ("no finished log left to delete" had been said, with 3 left)
    assert usage.kept_bytes == sum(p.stat().st_size for p in logs)
    usage = enforce(tmp_path, Budget(250_000, unreachable))  # the total is still kept
    assert [p.name for p, _ in usage.deleted] == [logs[0].name]  # 2 of ~100 kB left


def test_a_leftover_being_salvaged_counts_once_with_its_output(tmp_path: Path) -> None:
    """The source and its partial output both counted: a 256 MiB leftover had made the
    budget delete up to 256 MiB of old logs it did not ask for."""
    old = old_log(tmp_path, "20200101T000000Z", 100_000)
    stem = "robotd-20200102T000000Z"
    (tmp_path / f"{stem}.mcap.active").write_bytes(b"x" * 300_000)
    (tmp_path / f"{stem}.mcap").write_bytes(b"y" * 250_000)  # the salvage's output so far
    usage = enforce(tmp_path, Budget(450_000, 0), keep_prefixes=(stem,))
    assert usage.deleted == () and old.exists()  # ~100 kB + 300 kB: within 450 kB
    assert 390_000 < usage.total_bytes < 450_000


def test_links_under_log_names_are_neither_counted_nor_followed(tmp_path: Path) -> None:
    """A symlink loop under a log's name had turned logging off for good (stat raised), and a
    link to a big file elsewhere counted towards the total and got real logs deleted."""
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    big = outside / "big.bin"
    big.write_bytes(b"z" * 500_000)
    logs_dir = tmp_path / "logs"
    logs_dir.mkdir()
    kept = old_log(logs_dir, "20200102T000000Z", 100_000)
    (logs_dir / "robotd-20200101T000000Z.mcap").symlink_to(big)
    loop = logs_dir / "robotd-20200103T000000Z.mcap"
    loop.symlink_to(loop.name)
    (logs_dir / "robotd-20200104T000000Z.mcap.active").symlink_to(big)
    usage = enforce(logs_dir, Budget(200_000, 0))
    assert usage.deleted == () and kept.exists() and big.exists()
    assert usage.total_bytes == kept.stat().st_size
    assert finished_logs(logs_dir) == [kept]


def test_budget_full_disk_and_recovery_without_stopping_control(
    tmp_path: Path, small_disk: Path
) -> None:
    old = [old_log(small_disk, f"2020010{d}T000000Z", MiB) for d in range(1, 6)]  # 5 MiB
    config = tmp_path / "robotd.toml"
    config.write_text(f"[log]\nmax_total_bytes = {int(3.5 * MiB)}\nmin_free_bytes = "
                      f"{MiB // 2}\nretry_seconds = 0.5\n")
    with running_daemon(tmp_path, None, "--config", str(config),
                        name="diskbot") as (daemon, client):
        # At start (before the bus is up: the events go to stderr and the log): the two
        # oldest go (5 MiB -> 3 MiB + the new file), one event each.
        lines = [ln for ln in daemon.stderr().splitlines() if "event log_deleted" in ln]
        assert [ln.split()[9] for ln in lines] == [old[0].name, old[1].name], lines
        assert [p.name for p in finished_logs(small_disk)] == [p.name for p in old[2:]]
        # Fill the disk with something that is not a log: logging has to stop.
        filler = tmp_path / "logs" / "filler"
        with filler.open("wb") as f, pytest.raises(OSError):
            while True:
                f.write(b"\0" * 65536)
                f.flush()
        wait_for(lambda: client.events_since(0, "log_off"), 20)
        assert not [p for p in small_disk.glob("*.mcap.active") if p.stat().st_size == 0]
        filler.unlink()  # space is back: logging resumes by itself
        wait_for(lambda: client.events_since(0, "log_on"), 20)
        status = wait_for(lambda: (s := client.rec["status"].latest()) and
                          s["log"]["state"] == "ok" and s, 10)
        assert status["log"]["deleted"] >= 2
        ticks = [o["tick"] for _, o in client.rec["odom"].snapshot()]
        assert ticks == list(range(ticks[0], ticks[0] + len(ticks)))  # no tick missed
        assert status["loop"]["missed"] == 0
        assert daemon.stop() == 0
    # A file the full disk cut may stay .active with what was flushed (salvaged at the next
    # start); nothing empty is left behind.
    for n, cut in enumerate(small_disk.glob("*.mcap.active")):
        assert salvage(cut, tmp_path / f"cut{n}.mcap").messages > 0
