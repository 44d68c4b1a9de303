"""Figures measured on a running robotd against the simulated base over a pty.

Each group starts its own daemon(s) on a free loopback port, measures a figure and its floor in
the same run, stops everything, and returns :class:`~bench.report.Figure` s.
"""

from __future__ import annotations

import contextlib
import json
import math
import random
import statistics
import subprocess
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.procs import (
    PYTHON,
    ROOT,
    Daemon,
    Recorder,
    Worker,
    bus_client,
    cpu_main_thread_seconds,
    cpu_sched_seconds,
    cpu_stat_seconds,
    endpoint,
    free_port,
    rss_bytes,
    tool,
    wait_until,
)
from bench.report import (
    Figure,
    at_least,
    at_least_floor_factor,
    at_most,
    below,
    not_measured,
    summary,
    within_floor_factor,
)

NAME = "bench"
BAUD = 115200
MOTOR_FRAME_BYTES = 10  # COBS(type, seq, 2 x int16, crc16) + 0x00


@dataclass
class Context:
    """Shared by the groups of one run: quick or long, scratch space, logs made on the way."""

    long: bool = False
    root: Path = field(default_factory=lambda: Path(tempfile.mkdtemp(prefix="robotd-bench-")))
    logs: list[Path] = field(default_factory=list)
    ready_times: list[float] = field(default_factory=list)
    _n: int = 0

    def dir(self, name: str) -> Path:
        self._n += 1
        path = self.root / f"{self._n:02d}-{name}"
        path.mkdir(parents=True)
        return path

    def daemon(self, name: str, **kwargs: Any) -> Daemon:
        return Daemon(self.dir(name), **kwargs)

    def sim_daemon(self, name: str, lifetime: float, baud: int = 115200,
                   **kwargs: Any) -> tuple[Daemon, Worker]:
        """robotd --port <pty> with the simulated base in its own process (started here), its
        line at `baud`."""
        workdir = self.dir(name)
        link = workdir / "robot-base"
        sim = Worker("sim", "--link", str(link), "--duration", str(lifetime), "--baud", str(baud))
        sim.wait_ready()
        return Daemon(workdir, serial_port=str(link), **kwargs), sim


def key(leaf: str) -> str:
    return f"robot/{NAME}/{leaf}"


def _status_after(
    rec: Recorder, since: float, timeout: float = 3.0
) -> tuple[float, dict[str, Any]]:
    """The first status that arrived after monotonic ``since`` (waits for it)."""

    def first() -> tuple[float, bytes] | None:
        return next(((mono, raw) for _w, mono, raw in rec.samples if mono > since), None)

    wait_until(lambda: first() is not None, timeout, 0.002)
    got = first()
    if got is None:
        raise RuntimeError(f"no status from the daemon within {timeout} s")
    return got[0], json.loads(got[1])


def _link_up(*statuses: dict[str, Any]) -> None:
    """A figure measured with the serial link down would measure the wrong thing."""
    for st in statuses:
        if st["link"]["state"] != "up" or st["mode"] == "link_down":
            raise RuntimeError(f"serial link not up during the run: {st['link']}")


def _fmt_ms(stats: dict[str, float]) -> str:
    return ", ".join(f"{k} {v:.3g}" for k, v in stats.items())


# --- control tick lateness at 10 Hz, logging on, 1 kHz cmd_vel flood --------------------------


def lateness(ctx: Context) -> list[Figure]:
    duration = 60.0 if ctx.long else 20.0
    d, sim = ctx.sim_daemon("lateness", duration + 60)
    try:
        ctx.ready_times.append(d.start())
        with bus_client(d.endpoint) as session:
            rec = Recorder()
            session.declare_subscriber(key("status"), rec)
            floor = Worker("loop", "--rate", "10", "--duration", str(duration))
            flood = Worker("flood", "--connect", d.endpoint, "--key", key("cmd_vel"),
                           "--rate", "1000", "--duration", str(duration), "--wave", "0.5")
            floor.wait_ready()
            flood.wait_ready()
            t_start = time.monotonic()
            fl = floor.result(duration + 30)
            fr = flood.result(duration + 30)
            t_end = time.monotonic()
            # the last status published during the flood (its window: the last 600 ticks,
            # i.e. the flood's and the second or so before it)
            inside = [json.loads(p) for _w, m, p in rec.samples if t_start < m <= t_end]
            if not inside:
                raise RuntimeError("no status during the run")
            st = inside[-1]
            _link_up(st)
    finally:
        d.stop()
        sim.kill()
        ctx.logs += d.logs()
    lat = st["loop"]["lateness"]
    floor_ms = {k: v * 1e3 for k, v in summary(fl["lateness"]).items() if k != "n"}
    flood_rate = fr["sent"] / fr["elapsed"]
    note = (f"{duration:.0f} s at 10 Hz, flood {flood_rate:.0f} msg/s; daemon window: last "
            f"{min(st['loop']['ticks'], 600)} ticks, {st['loop']['missed']} missed, "
            f"{st['log'].get('dropped', '?')} log drops; work per tick "
            f"{_fmt_ms(st['loop']['work'])} ms")
    return [
        Figure("tick_lateness_p50", lat["p50_ms"], "ms", "(context)", floor_ms["p50"]),
        Figure("tick_lateness_p99", lat["p99_ms"], "ms", "<= 2x floor and < 1 ms",
               floor_ms["p99"], within_floor_factor(2.0, 1.0), note),
        Figure("tick_lateness_max", lat["max_ms"], "ms", "(context)", floor_ms["max"]),
    ]


# --- CPU per tick, odom latency, log bytes: one 10 Hz run with a 10 Hz teleop ----------------


@dataclass
class _PipelineRun:
    """What one 10 Hz run with a teleop measured, and its floor from the same minutes."""

    duration: float
    ticks: int
    wall: float
    per_tick: float  # us of CPU a tick, all threads, idle subtracted
    skeleton_tick: float
    cpu_note: str
    rss: tuple[int, int]  # the daemon's, the skeleton's
    status: tuple[dict[str, Any], dict[str, Any]]
    odom_latency: list[float]
    raw_latency: list[float]
    odom_size: int


def _pipeline_run(ctx: Context, name: str, command: tuple[str, ...] = ()) -> _PipelineRun:
    """robotd (or ``command`` in its place) at 10 Hz with a teleop and an odom subscriber, and
    in the same minutes the skeleton with the same wake-ups, an idle process and raw Zenoh."""
    duration = 120.0 if ctx.long else 20.0
    warmup = 2.0
    lifetime = str(duration + warmup + 20)
    d, sim = ctx.sim_daemon(name, duration + 60, command=command)
    zport, sport = free_port(), free_port()
    with contextlib.ExitStack() as stack:
        stack.callback(sim.kill)
        stack.callback(lambda: ctx.logs.extend(d.logs()))
        stack.callback(d.stop)
        ctx.ready_times.append(d.start())
        idle = stack.enter_context(Worker("idle", "--listen", endpoint(free_port()),
                                           "--duration", lifetime))
        bare = stack.enter_context(Worker("skeleton", "--listen", endpoint(free_port()),
                                           "--duration", lifetime,
                                           "--log-dir", str(ctx.dir(f"{name}-bare"))))
        # The floor: the skeleton with the daemon's wake-ups (its own simulated base, its own
        # teleop, a subscriber on its odom), so both sides do the same I/O per tick.
        skel_link = ctx.dir(f"{name}-skeleton") / "robot-base"
        stack.enter_context(Worker("sim", "--link", str(skel_link), "--duration", lifetime))
        skeleton = stack.enter_context(Worker(
            "skeleton", "--listen", endpoint(sport), "--duration", lifetime,
            "--link", str(skel_link), "--cmd-key", "bench/skeleton/cmd_vel",
            "--log-dir", str(skel_link.parent)))
        session = stack.enter_context(bus_client(d.endpoint))
        status, odom, skel_odom = Recorder(), Recorder(), Recorder()
        session.declare_subscriber(key("status"), status)
        session.declare_subscriber(key("odom"), odom)
        skel_session = stack.enter_context(bus_client(endpoint(sport)))
        skel_session.declare_subscriber("bench/skeleton/odom", skel_odom)
        teleop_args = ("--rate", "10", "--duration", str(duration + warmup + 3),
                       "--linear", "0.2", "--wave", "0.8")
        stack.enter_context(Worker("flood", "--connect", d.endpoint, "--key", key("cmd_vel"),
                                    *teleop_args))
        stack.enter_context(Worker("flood", "--connect", endpoint(sport), "--key",
                                    "bench/skeleton/cmd_vel", *teleop_args))
        if not wait_until(lambda: bool(odom.samples) and bool(skel_odom.samples), 5):
            raise RuntimeError("no odom from the daemon or the skeleton")
        size = len(odom.samples[-1][2])
        zpub = stack.enter_context(Worker(
            "zpub", "--listen", endpoint(zport), "--key", "bench/raw", "--rate", "10",
            "--duration", str(duration), "--size", str(size), "--settle", "1.0"))
        raw_session = stack.enter_context(bus_client(endpoint(zport)))
        raw = Recorder()
        raw_session.declare_subscriber("bench/raw", raw)
        time.sleep(warmup)

        def cpu() -> tuple[float, ...]:
            return (cpu_sched_seconds(d.pid), cpu_sched_seconds(idle.pid),
                    cpu_stat_seconds(d.pid), cpu_stat_seconds(idle.pid),
                    cpu_main_thread_seconds(d.pid), cpu_sched_seconds(skeleton.pid),
                    cpu_sched_seconds(bare.pid))

        m0, s0 = _status_after(status, time.monotonic())
        c0 = cpu()
        n_odom0 = len(odom.samples)
        time.sleep(duration - 1.0)
        m1, s1 = _status_after(status, time.monotonic())
        c1 = cpu()
        rss_d, rss_s = rss_bytes(d.pid), rss_bytes(skeleton.pid)
        odom_samples = odom.samples[n_odom0:]
        zpub.result(duration + 30)
        raw_samples = list(raw.samples)
    _link_up(s0, s1)
    ticks = s1["loop"]["ticks"] - s0["loop"]["ticks"]
    wall = m1 - m0
    d_cpu, i_cpu = c1[0] - c0[0], c1[1] - c0[1]
    d_stat, i_stat = c1[2] - c0[2], c1[3] - c0[3]
    per_tick = (d_cpu - i_cpu) / ticks * 1e6
    skeleton_tick = (c1[5] - c0[5] - i_cpu) / (wall * 10.0) * 1e6  # its own 10 Hz, minus idle
    bare_tick = (c1[6] - c0[6] - i_cpu) / (wall * 10.0) * 1e6
    main_tick = (c1[4] - c0[4]) / ticks * 1e6
    cpu_note = (f"{ticks} ticks in {wall:.1f} s, daemon {d_cpu / wall * 100:.1f}% of a core; "
                f"loop thread {main_tick:.0f} us/tick, other threads "
                f"{per_tick + i_cpu / ticks * 1e6 - main_tick:.0f} us/tick; tick handler wall "
                f"{_fmt_ms(s1['loop']['work'])} ms; utime+stime "
                f"{(d_stat - i_stat) / ticks * 1e6:.0f} us/tick (10 ms resolution); idle "
                f"{i_cpu / wall * 100:.2f}% of a core (subtracted from both); floor: "
                "`bench.worker skeleton` with the same wake-ups (its own simulated base and "
                f"teleop; {bare_tick:.0f} us/tick without them); teleop cmd_vel 10 Hz, sim in "
                "its own process")
    return _PipelineRun(
        duration=duration, ticks=ticks, wall=wall, per_tick=per_tick, skeleton_tick=skeleton_tick,
        cpu_note=cpu_note, rss=(rss_d, rss_s), status=(s0, s1),
        odom_latency=[(w - json.loads(p)["stamp"]) * 1e3 for w, _m, p in odom_samples],
        raw_latency=[(w - json.loads(p)["stamp"]) * 1e3 for w, _m, p in raw_samples],
        odom_size=size,
    )


def pipeline(ctx: Context) -> list[Figure]:
    run = _pipeline_run(ctx, "pipeline")
    s0, s1 = run.status
    o, r = summary(run.odom_latency), summary(run.raw_latency)
    log0, log1 = s0["log"], s1["log"]
    bytes_h = (log1["bytes"] - log0["bytes"]) / (s1["stamp"] - s0["stamp"]) * 3600 / 1e6
    return [
        Figure("cpu_per_tick", run.per_tick, "us", "<= 2000 us and <= 1.5x skeleton",
               run.skeleton_tick, within_floor_factor(1.5, 2000.0), run.cpu_note),
        Figure("rss_steady", run.rss[0] / 1e6, "MB", "<= 55 MB", run.rss[1] / 1e6,
               at_most(55.0), f"VmRSS of robotd --port (no bridges) after {run.duration:.0f} s; "
               "floor: the skeleton's"),
        Figure("tick_work_p50", s1["loop"]["work"]["p50_ms"] * 1e3, "us", "(context)",
               note="wall time of the tick handler itself (controller, publish, log calls), "
               "from the daemon's status"),
        Figure("odom_latency_p50", o["p50"], "ms", "(context)", r["p50"]),
        Figure("odom_latency_p99", o["p99"], "ms", "< 2 ms", r["p99"], below(2.0),
               f"{int(o['n'])} odom samples ({run.odom_size} B), raw floor {int(r['n'])} "
               "samples"),
        Figure("log_bytes_per_hour", bytes_h, "MB/h", "<= 10 MB/h", None, at_most(10.0),
               f"10 Hz, all topics, zstd; {log1.get('written', 0) - log0.get('written', 0)} "
               f"records in {s1['stamp'] - s0['stamp']:.1f} s, "
               f"{log1.get('dropped', 0)} dropped"),
    ]


def shell(ctx: Context) -> list[Figure]:
    """The pipeline run with ``bench.ablation`` in robotd's place: the shell's own cost."""
    run = _pipeline_run(ctx, "shell", command=(PYTHON, str(ROOT / "bench" / "ablation.py")))
    return [Figure(
        "cpu_per_tick_shell", run.per_tick, "us", "(context)", run.skeleton_tick,
        note="robotd with its controller frozen and its telemetry decode skipped once the "
        "link is up (bench/ablation.py): the shell's own cost, against the same floor as "
        f"cpu_per_tick ({run.per_tick / run.skeleton_tick:.2f}x); {run.cpu_note}")]


# --- cmd_vel put -> first motor frame reflecting it ------------------------------------------


def cmd_latency(ctx: Context) -> list[Figure]:
    from robotd.sim import SimBase

    samples_wanted = 150 if ctx.long else 40
    period = 0.1
    workdir = ctx.dir("cmd-latency")
    sim = SimBase(link_path=workdir / "robot-base").start()
    d = Daemon(workdir, serial_port=sim.path)
    lat: list[float] = []
    try:
        ctx.ready_times.append(d.start())
        t0 = sim._t0  # sim time 0 in this process's monotonic clock (pwm_history's origin)

        def pwm_after(t: float, nonzero: bool) -> float | None:
            """Monotonic time of the first PWM change after ``t`` that is (non)zero."""
            for ts, left, right in sim.pwm_history():
                if t0 + ts >= t and (left != 0 or right != 0) == nonzero:
                    return t0 + ts
            return None

        rng = random.Random(7)
        with bus_client(d.endpoint) as session:
            stop_pub = session.declare_publisher(key("stop"))
            cmd_pub = session.declare_publisher(key("cmd_vel"))
            cmd = json.dumps({"linear": 0.2, "angular": 0.0})
            time.sleep(0.5)
            misses = 0
            while len(lat) < samples_wanted and misses < 10:
                stop_pub.put("{}")
                time.sleep(period * 1.5)  # the stop has been applied at a tick: PWM 0 held
                if not wait_until(lambda: sim.snapshot().pwm == (0, 0), 1.0, 0.002):
                    misses += 1
                    continue
                time.sleep(rng.uniform(0.0, period))  # random phase against the ticks
                t_put = time.monotonic()
                cmd_pub.put(cmd)
                if not wait_until(lambda tp=t_put: pwm_after(tp, True) is not None, 1.0, 0.002):
                    misses += 1
                    continue
                got = pwm_after(t_put, True)
                assert got is not None
                lat.append((got - t_put) * 1e3)
    finally:
        d.stop()
        sim.close()
        ctx.logs += d.logs()
    if not lat:
        return [not_measured("cmd_to_motor_p99", "ms", "<= T + 2 ms", "no motor frame seen")]
    s = summary(lat)
    floor = (period + MOTOR_FRAME_BYTES * 10 / BAUD) * 1e3
    note = (f"{len(lat)} samples at 10 Hz, random phase; stop -> cmd_vel, first nonzero PWM "
            f"received by the simulated base; floor = T + one {MOTOR_FRAME_BYTES}-byte frame at "
            f"{BAUD} baud")
    return [
        Figure("cmd_to_motor_p50", s["p50"], "ms", "(context)", floor),
        Figure("cmd_to_motor_p99", s["p99"], "ms", "<= T + 2 ms", floor,
               lambda v, _f: v <= period * 1e3 + 2.0, note),
    ]


# --- highest loop rate with zero missed ticks ---------------------------------------------------


RATE_TRIAL_BAUD = 1_000_000
"""The simulated line of the loop-rate trials: a board on a faster line than the Uno's 115200
(a USB-native one), as 115200 cannot carry a batch frame every 2 ms: there the line, not the
loop, would be measured (the simulator paces the line since 2026-12-25: at 500 Hz a tick cost
770 us more, the frames queued on the wire)."""


def _rate_trial(ctx: Context, rate: float, duration: float) -> dict[str, Any]:
    d, sim = ctx.sim_daemon(f"rate-{rate:g}", duration + 60, baud=RATE_TRIAL_BAUD,
                            period=1.0 / rate)
    try:
        ctx.ready_times.append(d.start())
        with bus_client(d.endpoint) as session:
            rec = Recorder()
            session.declare_subscriber(key("status"), rec)
            teleop = Worker("flood", "--connect", d.endpoint, "--key", key("cmd_vel"),
                            "--rate", "10", "--duration", str(duration + 5), "--wave", "0.8")
            teleop.wait_ready()
            time.sleep(1.0)
            m0, s0 = _status_after(rec, time.monotonic())
            c0 = cpu_sched_seconds(d.pid)
            # the floor: a bare asyncio loop at the same rate, at the same time
            floor = Worker("loop", "--rate", str(rate), "--duration", str(duration - 1.5))
            floor.wait_ready()
            time.sleep(max(0.0, duration - 1.0))
            m1, s1 = _status_after(rec, time.monotonic())
            c1 = cpu_sched_seconds(d.pid)
            teleop.kill()
            floor_late = floor.result(30)["lateness"]
    finally:
        d.stop()
        sim.kill()
        ctx.logs += d.logs()
    _link_up(s0, s1)
    ticks = s1["loop"]["ticks"] - s0["loop"]["ticks"]
    return {
        "rate": rate,
        "missed": s1["loop"]["missed"] - s0["loop"]["missed"],
        "ticks": ticks,
        "seconds": m1 - m0,
        "cpu": (c1 - c0) / (m1 - m0),
        "p99_ms": s1["loop"]["lateness"]["p99_ms"],
        "dropped": s1["log"].get("dropped", 0) - s0["log"].get("dropped", 0),
        "floor_missed": sum(1 for x in floor_late if x >= 1.0 / rate),
        "floor_ticks": len(floor_late),
    }


def max_rate(ctx: Context) -> list[Figure]:
    duration = 60.0 if ctx.long else 6.0
    ladder = [200.0, 300.0, 500.0, 1000.0]
    trials: list[dict[str, Any]] = []
    best: float | None = None
    for rate in ladder:
        t = _rate_trial(ctx, rate, duration)
        trials.append(t)
        if t["missed"] != 0:
            break
        best = rate
    if best is None:
        for rate in (100.0, 50.0):
            t = _rate_trial(ctx, rate, duration)
            trials.append(t)
            if t["missed"] == 0:
                best = rate
                break
    floor_ok = [t["rate"] for t in trials if t["floor_missed"] == 0]
    text = "; ".join(f"{t['rate']:g} Hz: {t['missed']} missed of {t['ticks']}, "
                     f"cpu {t['cpu'] * 100:.0f}%, p99 {t['p99_ms']:.2f} ms, "
                     f"{t['dropped']} log drops, bare-loop floor {t['floor_missed']} late "
                     f"by > T of {t['floor_ticks']}" for t in trials)
    mode = "" if ctx.long else f"QUICK MODE: {duration:.0f} s per rate (not 60 s); "
    return [
        Figure("max_loop_rate", best if best is not None else 0.0, "Hz", ">= 200 Hz", None,
               at_least(200.0), mode + text),
        Figure("max_loop_rate_floor", max(floor_ok) if floor_ok else 0.0, "Hz", "(context)",
               note="a bare asyncio call_at loop in the same trials: highest tried rate with "
               "no tick late by more than T (the machine's own limit)"),
        *_marginal_cpu(trials),
    ]


def _marginal_cpu(trials: list[dict[str, Any]]) -> list[Figure]:
    """CPU of one more tick per second: the slope of CPU against rate over the trials."""
    if len(trials) < 2:
        return []
    lo, hi = min(trials, key=lambda t: t["rate"]), max(trials, key=lambda t: t["rate"])
    slope = (hi["cpu"] - lo["cpu"]) / (hi["rate"] - lo["rate"]) * 1e6
    return [Figure("cpu_per_extra_tick", slope, "us", "<= 300 us", None, at_most(300.0),
                   note=f"d(CPU)/d(rate) between {lo['rate']:g} and {hi['rate']:g} Hz: the "
                   "per-tick part of the cost, without the per-second part (telemetry, timers)")]


# --- start-up and robotctl ------------------------------------------------------------------------


def _wall(argv: list[str], timeout: float = 30.0) -> tuple[float, int]:
    t0 = time.monotonic()
    proc = subprocess.run(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                          stderr=subprocess.DEVNULL, timeout=timeout, check=False)
    return time.monotonic() - t0, proc.returncode


def startup(ctx: Context) -> list[Figure]:
    runs = 5 if ctx.long else 3
    zenoh_floor = [_wall([PYTHON, "-c", "import zenoh"])[0] for _ in range(runs)]
    ready: list[float] = []
    status_times: list[float] = []
    codes: list[int] = []
    for k in range(runs):
        d = ctx.daemon(f"startup-{k}")
        try:
            ready.append(d.start())
            if k == runs - 1:
                time.sleep(1.2)  # a status has been published
                rng = random.Random(3)
                for _ in range(2 * runs + 1):
                    # a random phase against the daemon's 1 Hz status publication
                    time.sleep(rng.uniform(0.0, 1.0))
                    wall, code = _wall([tool("robotctl"), "--name", NAME, "--connect",
                                        d.endpoint, "status"])
                    status_times.append(wall)
                    codes.append(code)
        finally:
            d.stop()
            ctx.logs += d.logs()
    floor = statistics.median(zenoh_floor)
    others = ", ".join(f"{x:.2f}" for x in ctx.ready_times)
    return [
        Figure("robotd_start_to_ready", statistics.median(ready), "s", "<= 0.3 s quiet", floor,
               at_most(0.3), f"median of {runs} (READY over NOTIFY_SOCKET, logging on); "
               f"runs {', '.join(f'{x:.2f}' for x in ready)}"
               + (f"; other starts this run {others}" if others else "")),
        Figure("robotctl_status_wall", statistics.median(status_times), "s", "< 0.5 s", floor,
               below(0.5), f"median of {len(status_times)} at random phases of the 1 Hz status, "
               f"exit codes {sorted(set(codes))}; runs "
               f"{', '.join(f'{x:.2f}' for x in status_times)}"),
    ]


# --- robotctl recompute -----------------------------------------------------------------------


def _largest_log(ctx: Context) -> Path | None:
    from mcap.reader import make_reader

    best, best_n = None, 0
    for path in ctx.logs:
        try:
            with path.open("rb") as f:
                summ = make_reader(f).get_summary()
        except Exception:
            continue
        if summ is None or summ.statistics is None:
            continue
        chans = {c.id: c.topic for c in summ.channels.values()}
        n = sum(v for cid, v in summ.statistics.channel_message_counts.items()
                if chans.get(cid) == "/control/input")
        if n > best_n:
            best, best_n = path, n
    return best


def _best_of(fn: Callable[[], Any], repeat: int) -> tuple[float, Any]:
    best, out = math.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def recompute(ctx: Context) -> list[Figure]:
    from mcap.reader import make_reader

    from robotd.logs.recompute import recompute_file

    path = _largest_log(ctx)
    if path is None:  # no log from another group: make one (200 Hz, 5 s)
        t = _rate_trial(ctx, 200.0, 5.0)
        del t
        path = _largest_log(ctx)
    if path is None:
        return [not_measured("recompute_throughput", "MB/s", ">= 0.7x floor",
                             "no log with /control/input")]
    size = path.stat().st_size

    def floor_pass() -> int:
        n = 0
        with path.open("rb") as f:
            for _s, _c, m in make_reader(f).iter_messages():
                json.loads(m.data)
                n += 1
        return n

    repeat = 3
    t_floor, n_msgs = _best_of(floor_pass, repeat)
    t_rc, result = _best_of(lambda: recompute_file(path), repeat)
    mb = size / 1e6
    note = (f"{path.name}: {mb:.2f} MB, {n_msgs} messages, {result.ticks} ticks; recompute "
            f"{result.ticks / t_rc:.0f} ticks/s, ok={result.ok}; "
            f"best of {repeat}, in-process")
    return [Figure("recompute_throughput", mb / t_rc, "MB/s", ">= 0.7x floor", mb / t_floor,
                   at_least_floor_factor(0.7), note)]


# --- RSS growth over an hour at 100 Hz (--long only) -------------------------------------------


def rss(ctx: Context) -> list[Figure]:
    if not ctx.long:
        return [not_measured("rss_growth_1h", "MB", "< 5 MB", "--long only")]
    d, sim = ctx.sim_daemon("rss", 3800, period=0.01)
    try:
        ctx.ready_times.append(d.start())
        teleop = Worker("flood", "--connect", d.endpoint, "--key", key("cmd_vel"),
                        "--rate", "10", "--duration", "3700", "--wave", "0.8")
        teleop.wait_ready()
        time.sleep(60.0)  # warm-up: caches, the status window, the first log chunk
        r0 = rss_bytes(d.pid)
        time.sleep(3600.0)
        r1 = rss_bytes(d.pid)
        teleop.kill()
    finally:
        d.stop()
        sim.kill()
        ctx.logs += d.logs()
    return [Figure("rss_growth_1h", (r1 - r0) / 1e6, "MB", "< 5 MB", None, below(5.0),
                   f"RSS {r0 / 1e6:.1f} -> {r1 / 1e6:.1f} MB after 60 s warm-up, 100 Hz")]
