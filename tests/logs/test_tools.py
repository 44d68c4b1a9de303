"""robotctl info / replay / plot / recover on real files, and every log tool on bad ones."""

from __future__ import annotations

import contextlib
import json
import shutil
import threading
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from robotctl.cli import main
from robotd.logs import ACTIVE_SUFFIX
from robotd.logs.sink import McapLogSink
from tests.conftest import pick_free_port

from .synthetic import controller_metadata, controller_run, write_run
from .test_sink import wait_for

TICKS = 120


def write_log(directory: Path, messages: Any, metadata: dict[str, Any]) -> Path:
    (path,) = write_run(directory, messages, metadata)
    return path


@pytest.fixture(scope="module")
def run_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("run")
    return write_log(d, controller_run(TICKS), controller_metadata())


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory: pytest.TempPathFactory, run_file: Path) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("bad")
    empty = d / "empty.mcap"
    empty.write_bytes(b"")
    text = d / "notes.mcap"
    text.write_text("this is a text file, not a log\n" * 20)
    truncated = d / "cut.mcap"
    data = run_file.read_bytes()
    truncated.write_bytes(data[: len(data) * 2 // 3])
    folder = d / "folder.mcap"
    folder.mkdir()
    return {
        "missing": d / "missing.mcap",
        "empty": empty,
        "not_mcap": text,
        "truncated": truncated,
        "directory": folder,
    }


REASONS = {
    "missing": "no such file",
    "empty": "empty file",
    "not_mcap": "not an MCAP file",
    "truncated": "truncated or unfinished",
    "directory": "not a regular file",
}


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


COMMANDS = [["info"], ["info", "--json"], ["replay", "--fast"], ["plot", "-o", "{tmp}/x.png"],
            ["recompute"], ["recover"]]
BAD_CASES = [
    pytest.param(kind, command, id=f"{'-'.join(command[:2]).replace('{tmp}/', '')}-{kind}")
    for command in COMMANDS
    for kind in sorted(REASONS)
    if not (command == ["recover"] and kind == "truncated")  # that one is recover's job
]


@pytest.mark.parametrize(("kind", "command"), BAD_CASES)
def test_bad_file_exits_1_naming_file_and_reason(
    capsys: pytest.CaptureFixture[str], bad_files: dict[str, Path], tmp_path: Path,
    kind: str, command: list[str],
) -> None:
    path = bad_files[kind]
    argv = [command[0], str(path), *(a.format(tmp=tmp_path) for a in command[1:])]
    rc, out, err = run(capsys, *argv)
    assert rc == 1, (out, err)
    assert str(path) in err
    assert REASONS[kind] in err
    assert "Traceback" not in out + err
    if kind == "truncated":
        assert "robotctl recover" in err  # and the way out


def test_info_text_and_json(capsys: pytest.CaptureFixture[str], run_file: Path) -> None:
    rc, out, _ = run(capsys, "info", str(run_file))
    assert rc == 0
    for topic in ("/control/input", "/odom", "/wheels", "/tf"):
        assert topic in out
    assert "foxglove.FrameTransform" in out and "testbot" in out
    rc, out, _ = run(capsys, "info", str(run_file), "--json")
    assert rc == 0
    info = json.loads(out)
    counts = {t["topic"]: t["count"] for t in info["topics"]}
    assert counts["/odom"] == counts["/control/input"] == TICKS
    assert counts["/status"] == TICKS // 10
    assert info["messages"] == sum(counts.values())
    assert info["duration_s"] == pytest.approx((TICKS - 1) * 0.1)
    rate = {t["topic"]: t["rate_hz"] for t in info["topics"]}["/odom"]
    assert rate == pytest.approx(10.0, rel=0.02)
    assert info["metadata"]["robotd"]["name"] == "testbot"
    assert info["compression"] == ["zstd"]


def test_plot_writes_png(capsys: pytest.CaptureFixture[str], run_file: Path,
                         tmp_path: Path) -> None:
    out_png = tmp_path / "run.png"
    rc, out, err = run(capsys, "plot", str(run_file), "-o", str(out_png))
    assert rc == 0, err
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"{TICKS} odom, {TICKS} wheels" in out


def test_plot_without_plottable_topics(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = write_log(tmp_path / "l", [("/events", {"kind": "x"}, 1_797_143_400_000_000_000)], {})
    rc, _, err = run(capsys, "plot", str(path), "-o", str(tmp_path / "x.png"))
    assert rc == 1 and "no /odom or /wheels" in err and str(path) in err


def test_plot_unwritable_output(capsys: pytest.CaptureFixture[str], run_file: Path,
                                tmp_path: Path) -> None:
    """Checked as the arguments are read (exit 2); `-o out.txt` had ended in matplotlib's
    traceback."""
    (tmp_path / "file").write_text("x")
    (tmp_path / "dir.png").mkdir()
    for target, why in ((tmp_path / "file" / "out.png", "no such directory"),
                        (tmp_path / "out.txt", "a plot is a PNG"),
                        (tmp_path / "dir.png", "not a file")):
        with pytest.raises(SystemExit) as info:  # argparse's exit, before any file is read
            run(capsys, "plot", str(run_file), "-o", str(target))
        err = capsys.readouterr().err
        assert info.value.code == 2 and why in err and "Traceback" not in err, err


def test_recover_truncated_file(capsys: pytest.CaptureFixture[str], run_file: Path,
                                tmp_path: Path) -> None:
    torn = tmp_path / f"robotd-x{ACTIVE_SUFFIX}"
    data = run_file.read_bytes()
    torn.write_bytes(data[: len(data) - 5000])
    rc, out, err = run(capsys, "recover", str(torn))
    assert rc == 0, err
    fixed = tmp_path / "robotd-x.mcap"
    assert f"into {fixed}" in out
    assert torn.exists()  # by hand, the source is kept
    with fixed.open("rb") as f:
        reader = make_reader(f)
        n = reader.get_summary().statistics.message_count
    assert n > 0 and f"recovered {n} messages" in out
    rc, out, _ = run(capsys, "recover", str(fixed))
    assert rc == 0 and "nothing to recover" in out
    rc, out, _ = run(capsys, "recover", "--json", str(fixed))  # was that line, as text
    assert rc == 0 and json.loads(out) == {
        "file": str(fixed), "recovered": False,
        "reason": "a finished, readable MCAP file: nothing to recover"}
    rc, out, _ = run(capsys, "info", str(fixed))
    assert rc == 0


def test_recover_never_writes_over_a_file_nor_an_empty_one(
        capsys: pytest.CaptureFixture[str], run_file: Path, tmp_path: Path) -> None:
    """`recover -o` had replaced whatever file it named, and a leftover of no whole message
    had given an empty file and exit 0."""
    torn = tmp_path / f"robotd-y{ACTIVE_SUFFIX}"
    data = run_file.read_bytes()
    torn.write_bytes(data[: len(data) - 5000])
    precious = tmp_path / "precious.txt"
    precious.write_text("precious")
    rc, _, err = run(capsys, "recover", str(torn), "-o", str(precious))
    assert rc == 1 and "File exists" in err and precious.read_text() == "precious"
    garbage = tmp_path / f"robotd-z{ACTIVE_SUFFIX}"
    garbage.write_bytes(data[:8] + bytes(range(256)) * 20)  # the magic, then no record
    rc, _, err = run(capsys, "recover", str(garbage))
    assert rc == 1 and "nothing recovered" in err
    assert not (tmp_path / "robotd-z.mcap").exists()


@pytest.fixture()
def zenoh_listener() -> Any:
    """A Zenoh router on a free loopback port, and what it hears on robot/**."""
    import zenoh

    endpoint = f"tcp/127.0.0.1:{pick_free_port()}"
    config = zenoh.Config()
    config.insert_json5("mode", '"router"')
    config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("connect/endpoints", "[]")
    session = zenoh.open(config)
    heard: list[tuple[str, bytes]] = []
    lock = threading.Lock()

    def on_sample(sample: Any) -> None:
        with lock:
            heard.append((str(sample.key_expr), sample.payload.to_bytes()))

    sub = session.declare_subscriber("robot/**", on_sample)
    try:
        yield endpoint, heard
    finally:
        sub.undeclare()
        session.close()


def logged(path: Path, topics: set[str]) -> list[tuple[str, bytes]]:
    with path.open("rb") as f:
        return [
            (c.topic, m.data)
            for _s, c, m in make_reader(f).iter_messages(log_time_order=True)
            if c.topic in topics
        ]


def test_replay_reaches_subscriber_in_order(
    capsys: pytest.CaptureFixture[str], run_file: Path, zenoh_listener: Any
) -> None:
    endpoint, heard = zenoh_listener
    rc, out, err = run(capsys, "--connect", endpoint, "replay", str(run_file), "--fast")
    assert rc == 0, err
    expected = [(f"robot/testbot/{t[1:]}", d)
                for t, d in logged(run_file, {"/odom", "/wheels", "/status"})]
    with contextlib.suppress(AssertionError):
        wait_for(lambda: len(heard) >= len(expected), "every replayed sample")
    assert len(heard) == len(expected)
    assert heard == expected  # same payloads, original order
    assert f"replayed {len(expected)} messages" in out


def test_replay_with_name_topic_and_speed(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, zenoh_listener: Any
) -> None:
    endpoint, heard = zenoh_listener
    short = write_log(tmp_path / "l", controller_run(5), controller_metadata())
    rc, _, err = run(capsys, "--connect", endpoint, "replay", str(short), "--speed", "20",
                     "--as", "ghost", "--topic", "/control/input")
    assert rc == 0, err
    wait_for(lambda: len(heard) >= 5, "five tick inputs")
    assert [k for k, _ in heard] == ["robot/ghost/control/input"] * 5


def test_replay_onto_a_live_robot_is_refused(
    capsys: pytest.CaptureFixture[str], run_file: Path, zenoh_listener: Any
) -> None:
    import zenoh

    endpoint, heard = zenoh_listener
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"client"')
    cfg.insert_json5("connect/endpoints", f'["{endpoint}"]')
    live = zenoh.open(cfg)
    try:
        token = live.liveliness().declare_token("robot/testbot/alive")
        rc, _, err = run(capsys, "--connect", endpoint, "replay", str(run_file), "--fast")
        assert rc == 1 and "robot 'testbot' is live on this bus" in err and "--as NAME" in err
        assert heard == []
        rc, _, err = run(capsys, "--connect", endpoint, "replay", str(run_file), "--fast",
                         "--as", "testbot")
        assert rc == 1
        rc, _, err = run(capsys, "--connect", endpoint, "replay", str(run_file), "--fast",
                         "--as", "ghost")
        assert rc == 0, err
        token.undeclare()
    finally:
        live.close()


def test_a_robot_that_comes_up_during_a_replay_ends_it(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, zenoh_listener: Any
) -> None:
    """The live check ran once, at the start: a robotd of that name started during a replay of
    /goal and /tune obeyed them (a relay ran its wheel for a second)."""
    import zenoh

    endpoint, heard = zenoh_listener
    log = write_log(tmp_path / "l", controller_run(40), controller_metadata())  # 4 s of ticks
    done: list[int] = []
    replay = threading.Thread(target=lambda: done.append(main(
        ["--connect", endpoint, "replay", str(log), "--as", "late", "--topic",
         "/control/input"])))
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"client"')
    cfg.insert_json5("connect/endpoints", f'["{endpoint}"]')
    daemon = zenoh.open(cfg)
    replay.start()
    try:
        wait_for(lambda: len(heard) >= 2, "the replay under way")
        # what a starting robotd declares first, before it subscribes to any command
        token = daemon.liveliness().declare_token("robot/late/instance/" + "a" * 32)
        replay.join(timeout=20)
        token.undeclare()
    finally:
        replay.join(timeout=20)
        daemon.close()
    err = capsys.readouterr().err
    assert done == [1], err
    assert "a robotd named 'late' came up on this bus during the replay: stopped after" in err
    assert 2 <= len(heard) < 40


def test_replay_unreachable_router(capsys: pytest.CaptureFixture[str], run_file: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{pick_free_port()}"  # nobody listens
    rc, _, err = run(capsys, "--connect", endpoint, "replay", str(run_file), "--fast")
    assert rc == 1 and endpoint in err and "Traceback" not in err


def test_replay_bad_speed_is_usage_error(capsys: pytest.CaptureFixture[str],
                                         run_file: Path) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["replay", str(run_file), "--speed", "-1"])
    assert exc.value.code == 2
    assert "must be > 0: '-1'" in capsys.readouterr().err


def test_copy_of_live_file_is_truncated_for_info(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    sink = McapLogSink(tmp_path, schemas={}, metadata={}, flush_seconds=0.02, fsync=False)
    sink.start()
    sink.log("/odom", {"x": 1.0}, 1_797_143_400_000_000_000)
    wait_for(lambda: sink.status()["flushed"] == 1, "a flush")
    live = next(tmp_path.glob(f"*{ACTIVE_SUFFIX}"))
    copy = tmp_path / "copy.mcap"
    shutil.copy(live, copy)
    sink.close()
    rc, _, err = run(capsys, "info", str(copy))
    assert rc == 1 and "truncated or unfinished" in err


def test_replay_keeps_the_files_spacing_scaled_and_skips_clock_steps() -> None:
    """A jump of the log's clock had been slept through (hours: replay looked hung), and one
    back had sent every later message at once."""
    from robotctl.cmd_logs import ReplayClock

    first = 1_000_000_000
    times = [first, 1_100_000_000, 1_300_000_000]
    for speed, waits in ((1.0, [0.0, 0.1, 0.3]), (2.0, [0.0, 0.05, 0.15])):
        clock = ReplayClock(speed)
        assert [clock.wait(t, 10.0)[0] for t in times] == pytest.approx(waits)
    clock = ReplayClock(None)
    assert [clock.wait(t, 10.0) for t in times] == [(0.0, None)] * 3
    # Slowed down, a tick's 0.1 s is a 10 s wait: no jump (each had counted as one, and the
    # whole log went out at once)
    clock = ReplayClock(0.01)
    waits = [clock.wait(t, 10.0) for t in times]
    assert [step for _, step in waits] == [None] * 3
    assert [wait for wait, _ in waits] == pytest.approx([0.0, 10.0, 30.0])
    clock = ReplayClock(1.0)  # sent as due: the clock of the replay follows
    assert clock.wait(first, 10.0) == (0.0, None)
    assert clock.wait(first + 3600 * 10**9, 10.0) == (0.0, 3600.0)  # an hour ahead: now
    assert clock.wait(first + 3600 * 10**9 + 10**8, 10.0) == pytest.approx((0.1, None))
    assert clock.wait(first + 3599 * 10**9, 10.1)[1] == pytest.approx(-1.1)  # back: now
    assert clock.wait(first + 3599 * 10**9 + 10**8, 10.1) == pytest.approx((0.1, None))


def test_replay_unknown_topic(capsys: pytest.CaptureFixture[str], run_file: Path) -> None:
    rc, _, err = run(capsys, "replay", str(run_file), "--topic", "/nope", "--fast")
    assert rc == 1 and "no topic /nope" in err and str(run_file) in err and "/odom" in err


def test_replay_refuses_a_name_from_the_file_that_is_no_robot_name(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """A file named `*` in its metadata had passed the "robot is live" check and published on
    robot/*/..., reaching every robot's subscribers (a live `goto --wait` took its
    goal_reached)."""
    meta = controller_metadata()
    path = write_log(tmp_path, controller_run(5), {**meta, "name": "*"})
    rc, _out, err = run(capsys, "replay", "--fast", str(path))
    assert rc == 1 and "'*', is not a robot name; give --as NAME" in err


def test_info_and_plot_of_hostile_strings_and_values(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """Markup in a topic, a metadata value or the file name was rich markup (MarkupError, or
    "run[bogus]" shown as "run"); a wheel value "fast" was a ValueError traceback in plot."""
    from mcap.writer import Writer

    path = tmp_path / "run[bogus].mcap"
    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("robotd", {"name": "see [/]", "note": "[bold]x"})
        ch = w.register_channel("/odom[/]", "json", w.register_schema("x", "jsonschema", b"{}"))
        w.add_message(ch, 1, b'{"x": 1}', 1, 1)
        wheels = w.register_channel("/wheels", "json", 0)
        side = {"target": "fast", "measured": 1, "pwm": 1, "p": 0, "i": 0, "d": 0}
        w.add_message(wheels, 2, json.dumps({"left": side, "right": side}).encode(), 2, 1)
        w.finish()
    rc, out, err = run(capsys, "info", str(path))
    assert rc == 0, err
    assert "run[bogus].mcap" in out and "/odom[/]" in out and "see [/]" in out
    assert "[bold]x" in out
    rc, _out, err = run(capsys, "plot", str(path), "-o", str(tmp_path / "x.png"))
    assert rc == 1 and "lacks the fields plot needs" in err and "Traceback" not in err


def test_recover_a_finished_file_whose_chunk_is_damaged(
        capsys: pytest.CaptureFixture[str], run_file: Path, tmp_path: Path) -> None:
    """Only its summary had been read: a flipped bit inside a chunk passed for readable,
    "nothing to recover", while recompute and plot refused the file."""
    damaged = tmp_path / "robotd-d.mcap"
    data = bytearray(run_file.read_bytes())
    with run_file.open("rb") as f:
        (chunk,) = make_reader(f).get_summary().chunk_indexes
    data[chunk.chunk_start_offset + chunk.chunk_length - 20] ^= 0xFF  # in its only chunk
    damaged.write_bytes(bytes(data))
    rc, out, err = run(capsys, "recover", str(damaged))
    assert "nothing to recover" not in out and "Traceback" not in err
    assert "finished, but" in err and "recovering what comes before" in err
    assert rc == 1 and "nothing recovered: no whole message before" in err  # none before it
    rc, out, _ = run(capsys, "recover", "--json", str(damaged))  # it named a file it removed
    report = json.loads(out)
    assert rc == 1 and report["output"] is None and report["messages"] == 0
    assert report["error"].startswith("no whole message before")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["robotd-d.mcap"]


def test_a_sparse_topic_is_replayed_on_the_files_own_timeline() -> None:
    """Two goals 30 s apart among the ticks: the gap between the goals had been taken for a step
    of the log's clock (each sparse gap beyond 5 s was), and both went out at once."""
    from robotctl.cmd_logs import ReplayClock, paced
    from robotd.logs.reader import Message

    def at(topic: str, seconds: float) -> Message:
        return Message(Path("f.mcap"), topic, int(1e12 + seconds * 1e9), 0, b"{}")

    file = [at("/control/input", k * 0.1) for k in range(400)]
    file += [at("/goal", 2.05), at("/goal", 32.05), at("/goal", 70.0)]
    file.sort(key=lambda m: m.log_time)
    clock_now = [100.0]
    steps: list[float] = []
    sent: list[tuple[float, float]] = []  # (simulated time sent, its log second)
    for message in paced(iter(file), {"/goal"}, 2, ReplayClock(10.0), lambda: clock_now[0],
                         lambda s: clock_now.__setitem__(0, clock_now[0] + s),
                         lambda step, _t: steps.append(step)):
        sent.append((clock_now[0], (message.log_time - 1e12) / 1e9))
    assert steps == []  # no jump of the log's clock
    assert [log for _, log in sent] == [2.05, 32.05]  # the two asked for, then it stops
    assert sent[1][0] - sent[0][0] == pytest.approx(3.0)  # 30 s of the file at --speed 10
    assert sent[0][0] == 100.0  # from the first one asked for, not from the file's start
