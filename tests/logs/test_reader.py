"""robotd.logs.reader: one file or a run in log-time order; damaged files and bad records are
named, never raised as something else; robotctl plot over the files of a run."""

from __future__ import annotations

import math
import os
import shutil
from pathlib import Path
from typing import Any

import pytest
from mcap.writer import CompressionType, Writer

from robotctl.cli import main
from robotd.logs import STATE_TOPIC, reader
from robotd.logs.reader import LogError, iter_messages, iter_records, iter_run, open_log, open_run

from .synthetic import T0_NS, controller_metadata, controller_run, write_run

TICKS = 90


@pytest.fixture(scope="module")
def rotated(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    return write_run(tmp_path_factory.mktemp("run"), controller_run(TICKS, state_every=30),
                     controller_metadata())


def test_a_run_reads_in_log_time_order_whatever_order_it_is_given(rotated: list[Path]) -> None:
    run = open_run(reversed(rotated))
    assert [log.path for log in run.files] == rotated and run.damaged == []
    messages = list(iter_run(run))
    times = [m.log_time for m in messages]
    assert times == sorted(times)
    ticks = [m.record()["tick"] for m in messages if m.topic == "/control/input"]
    assert ticks == list(range(1, TICKS + 1))  # nothing lost or doubled across the files
    states = [(m.path, m.record()["tick"]) for m in messages if m.topic == STATE_TOPIC]
    assert states == list(zip(rotated, (1, 31, 61), strict=True))
    assert sum(1 for _ in iter_messages(run.files[1], ["/odom"])) == 30


def test_metadata_and_counts(rotated: list[Path]) -> None:
    log = open_log(rotated[1])
    assert log.robot_name == "testbot"
    assert log.robot["file_index"] == "1"
    assert log.topic_counts()["/control/input"] == 30
    assert log.start_ns < log.end_ns


def test_damaged_files_of_a_run_are_reported_and_the_rest_is_read(
    rotated: list[Path], tmp_path: Path
) -> None:
    cut = tmp_path / "cut.mcap"
    data = rotated[1].read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    text = tmp_path / "notes.mcap"
    text.write_text("not a log\n")
    run = open_run([rotated[0], cut, text, tmp_path / "missing.mcap", rotated[2]])
    assert [log.path for log in run.files] == [rotated[0], rotated[2]]
    reasons = sorted(str(e) for e in run.damaged)
    assert len(reasons) == 3
    assert f"{cut}: truncated or unfinished" in reasons[0]
    assert f"{tmp_path / 'missing.mcap'}: no such file" in reasons[1]
    assert f"{text}: not an MCAP file" in reasons[2]
    assert sum(1 for m in iter_run(run) if m.topic == "/control/input") == 60


def test_a_corrupt_chunk_mid_file_ends_that_file_in_a_run(
    rotated: list[Path], tmp_path: Path
) -> None:
    broken = tmp_path / "broken.mcap"
    data = bytearray(rotated[0].read_bytes())
    data[len(data) // 3] ^= 0xFF  # inside a compressed chunk: the footer is still there
    broken.write_bytes(bytes(data))
    run = open_run([broken, rotated[1]])
    if run.damaged:  # the flipped byte hit the index: the file does not even open
        assert str(broken) in str(run.damaged[0])
    list(iter_run(run))
    assert any(str(broken) in str(e) for e in run.damaged)
    with pytest.raises(LogError, match=str(broken)):
        list(iter_messages(open_log(broken)))


def records_file(path: Path, data: bytes) -> Path:
    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("x", "jsonschema", b"{}")
        ch = w.register_channel("/odom", "json", sid)
        w.add_message(ch, T0_NS, b'{"x": 1, "y": 0, "theta": 0}', T0_NS, 1)
        w.add_message(ch, T0_NS + 1, data, T0_NS + 1, 2)
        w.finish()
    return path


@pytest.mark.parametrize(("data", "reason"), [
    (b'{"x": ', "not valid JSON"),
    (b"\xff\xfe\x00", "not valid JSON"),
    (b"[1, 2]", "not a JSON object but list"),
    (b"[" * 100_000, "nested too deeply"),  # was a RecursionError
])
def test_a_record_that_does_not_parse_is_named(tmp_path: Path, data: bytes, reason: str) -> None:
    path = records_file(tmp_path / "bad.mcap", data)
    got = iter_records(open_log(path), ["/odom"])
    assert next(got)[1] == {"x": 1, "y": 0, "theta": 0}
    with pytest.raises(LogError) as exc:
        next(got)
    assert str(exc.value).startswith(f"{path}: /odom at ")
    assert "(sequence 2)" in str(exc.value) and reason in str(exc.value)


def test_plot_of_a_run_and_of_a_run_with_a_damaged_file(
    capsys: pytest.CaptureFixture[str], rotated: list[Path], tmp_path: Path
) -> None:
    png = tmp_path / "run.png"
    assert main(["plot", *map(str, rotated), "-o", str(png)]) == 0
    assert f"({TICKS} odom, {TICKS} wheels samples)" in capsys.readouterr().out
    cut = tmp_path / "cut.mcap"
    shutil.copy(rotated[1], cut)
    cut.write_bytes(cut.read_bytes()[:-100])
    assert main(["plot", str(rotated[0]), str(cut), "-o", str(png)]) == 0
    out, err = capsys.readouterr()
    assert "(30 odom, 30 wheels samples)" in out
    assert f"warning: left out {cut}: truncated or unfinished" in err


def test_plot_breaks_the_lines_over_a_missing_file_and_says_so(
    capsys: pytest.CaptureFixture[str], rotated: list[Path], tmp_path: Path
) -> None:
    """The middle file of three left out had been drawn as straight ramps across its 3 s."""
    from robotctl.cmd_logs import plot_series

    gaps: list[str] = []
    odom, _ = plot_series(open_run([rotated[0], rotated[2]]), gaps)
    assert len(gaps) == 1 and "a gap of 3.1 s between" in gaps[0]
    assert sum(math.isnan(x) for x in odom.values["x"]) == 1  # one break, at the gap
    assert main(["plot", str(rotated[0]), str(rotated[2]), "-o", str(tmp_path / "g.png")]) == 0
    assert "warning: a gap of 3.1 s between" in capsys.readouterr().err
    gaps.clear()
    plot_series(open_run(rotated), gaps)
    assert gaps == []  # a whole run: none


def test_plot_refuses_files_of_two_robots(
    capsys: pytest.CaptureFixture[str], rotated: list[Path], tmp_path: Path
) -> None:
    """One robot's end had been joined to another's start by a straight line, as one run."""
    other = write_run(tmp_path / "other", controller_run(10),
                      {**controller_metadata(), "name": "otherbot"})
    assert main(["plot", str(rotated[0]), *map(str, other), "-o", str(tmp_path / "m.png")]) == 1
    assert "files of robots otherbot, testbot: plot each robot's apart" in capsys.readouterr().err


def test_plot_of_a_record_that_does_not_parse(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    path = records_file(tmp_path / "bad.mcap", b'{"x": ')
    assert main(["plot", str(path), "-o", str(tmp_path / "x.png")]) == 1
    err = capsys.readouterr().err
    assert f"robotctl: {path}: /odom at " in err and "not valid JSON" in err
    assert "Traceback" not in err


def one_odom_file(path: Path, **writer_options: Any) -> Path:
    """A finished file of one /odom message, written with these Writer options."""
    with path.open("wb") as f:
        w = Writer(f, **writer_options)
        w.start()
        ch = w.register_channel("/odom", "json", w.register_schema("x", "jsonschema", b"{}"))
        w.add_message(ch, T0_NS, b'{"x": 1, "y": 0, "theta": 0}', T0_NS, 1)
        w.finish()
    return path


def test_a_changed_byte_in_a_chunk_is_caught_by_its_crc(tmp_path: Path) -> None:
    """Uncompressed (or a zstd flip that still decodes), a changed byte gave other data and
    no error: `recompute` of such a file said "every output reproduced exactly"."""
    path = one_odom_file(tmp_path / "flipped.mcap", compression=CompressionType.NONE)
    data = path.read_bytes()
    assert data.count(b'"x": 1') == 1
    path.write_bytes(data.replace(b'"x": 1', b'"x": 7'))
    with pytest.raises(LogError, match="CRC"):
        list(iter_messages(open_log(path)))


def test_a_chunk_larger_than_a_log_holds_is_refused_before_it_is_read(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A 33 KB file declaring a huge chunk had been expanded in memory whole (2.1 GB)."""
    path = records_file(tmp_path / "big.mcap", b'{"x": 2}')
    monkeypatch.setattr(reader, "MAX_CHUNK_BYTES", 10)
    with pytest.raises(LogError, match=r"declares \d+ bytes uncompressed, over the 0 MiB"):
        open_log(path)


def bomb_file(path: Path, content: int) -> Path:
    """A finished log whose one zstd chunk declares its real size but whose frame states (and
    holds) `content` bytes: the library expands the frame's size, not the declared one."""
    import mcap.writer
    import zstandard

    frame = zstandard.ZstdCompressor().compress(b"\0" * content)
    real = mcap.writer.zstandard
    mcap.writer.zstandard = type("Z", (), {"compress": staticmethod(lambda data: frame)})
    try:
        return records_file(path, b'{"x": 1}')  # the Writer's default: zstd chunks
    finally:
        mcap.writer.zstandard = real


def test_a_chunk_whose_frame_holds_more_than_it_declares_is_refused_before_it_expands(
        tmp_path: Path) -> None:
    """A 38 kB file whose chunk declared 77 kB but whose zstd frame held 512 MiB made
    recompute, plot and recover take 550 MB (and any amount, a larger frame)."""
    path = bomb_file(tmp_path / "bomb.mcap", 8 * 2**20)
    assert path.stat().st_size < 4096
    with pytest.raises(LogError, match=r"zstd frame holds 8388608 bytes where it declares"):
        open_log(path)


def test_a_chunk_record_that_is_not_what_its_index_says_is_refused(tmp_path: Path) -> None:
    """The library expands a chunk as its record declares: an index of the true size before a
    record declaring 256 MiB (or an uncompressed index before a zstd record) passed the
    index's check, and an 8.6 kB file made recompute take 550 MB."""
    import struct

    from mcap.reader import make_reader

    path = records_file(tmp_path / "liar.mcap", b'{"x": 2}')
    with path.open("rb") as f:
        (index,) = make_reader(f).get_summary().chunk_indexes
    data = bytearray(path.read_bytes())
    struct.pack_into("<Q", data, index.chunk_start_offset + 1 + 8 + 8 + 8, 256 * 2**20)
    path.write_bytes(bytes(data))
    with pytest.raises(LogError, match=r"not the one its index describes \(zstd, 268435456"):
        open_log(path)


def test_a_summary_that_indexes_none_of_its_chunks_is_refused(tmp_path: Path) -> None:
    """With no chunk index, the library reads the file in order and expands each chunk as its
    record says, unchecked."""
    from mcap.writer import IndexType

    path = one_odom_file(tmp_path / "noindex.mcap", index_types=IndexType.NONE)
    with pytest.raises(LogError, match="a summary that counts 1 chunks indexes none"):
        open_log(path)


def test_file_order_gives_each_chunk_before_reading_the_next(tmp_path: Path) -> None:
    """The library queued every chunk's messages before it gave the first: a 14 MB file held
    152 MB for 3.7 s, and a damaged chunk hid the good ones before it ("recomputed 0 ticks")."""
    from mcap.reader import make_reader

    path = tmp_path / "chunks.mcap"
    with path.open("wb") as f:
        w = Writer(f, compression=CompressionType.NONE, chunk_size=200)
        w.start()
        ch = w.register_channel("/odom", "json", w.register_schema("x", "jsonschema", b"{}"))
        for i in range(30):
            w.add_message(ch, T0_NS + i, b'{"x": %d, "y": 0, "theta": 0}' % i, T0_NS + i, i)
        w.finish()
    with path.open("rb") as f:
        indexes = sorted(make_reader(f).get_summary().chunk_indexes,
                         key=lambda i: i.chunk_start_offset)
    assert len(indexes) >= 3
    data = bytearray(path.read_bytes())
    last = indexes[-1]  # a byte of the last chunk's records: its CRC no longer matches
    data[last.chunk_start_offset + last.chunk_length - 3] ^= 0x01
    path.write_bytes(bytes(data))
    got: list[int] = []
    with pytest.raises(LogError, match="CRC"):
        for m in iter_messages(open_log(path)):
            got.append(m.sequence)
    assert got and got == list(range(len(got))) and len(got) < 30  # the good ones, in order


def test_a_file_that_cannot_be_looked_at_is_named(tmp_path: Path) -> None:
    loop = tmp_path / "loop.mcap"
    loop.symlink_to(loop.name)
    with pytest.raises(LogError, match=r"loop\.mcap: cannot read: Too many levels"):
        open_log(loop)
    fifo = tmp_path / "fifo.mcap"
    os.mkfifo(fifo)
    with pytest.raises(LogError, match="not a regular file"):
        open_log(fifo)
