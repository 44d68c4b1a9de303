"""robotd --sim run by systemd under deploy/robotd.service's own sandbox and watchdog.

PID 1 here is not systemd, so the test starts a private `systemd --user` manager in its own
mount namespace (user_manager.sh) and runs the unit's [Service] section there, unchanged but
for what a user manager cannot do (switch user, system directories) and ExecStart (the
checkout's robotd --sim on a free loopback port). That proves, with the real seccomp filters:
CPython, numpy, pydantic and Zenoh's Rust library run under MemoryDenyWriteExecute=,
SystemCallFilter=@system-service, RestrictAddressFamilies= and the rest; READY=1 arrives
(Type=notify); WATCHDOG=1 keeps it alive past WatchdogSec=; a stopped control loop is killed
and restarted; SIGTERM stops it cleanly. Needs root and unshare; skips otherwise.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from tests.conftest import console_script, unavailable

from .secure import Inbox, free_port, wait_for

REPO = Path(__file__).resolve().parents[2]
UNIT = REPO / "deploy" / "robotd.service"
ROBOTD = console_script("robotd")
MANAGER = Path(__file__).with_name("user_manager.sh")
# A user manager cannot switch users or own system directories; the test unit drops these.
SYSTEM_ONLY = ("User=", "Group=", "SupplementaryGroups=", "StateDirectory", "WorkingDirectory=",
               "ConfigurationDirectory", "ExecStart=")
# Mount-only protections that a user manager in a container may not set up as a system manager
# would (here: no /proc/sys, /dev/kmsg remounts; ProtectProc= and ProtectControlGroups= give
# the service a mount namespace without the manager's runtime directory, so READY=1 could not
# be sent). Each is probed and dropped only when even `test -S <notify socket>` fails under it.
PROBED = ("ProtectKernelTunables=yes", "ProtectKernelLogs=yes", "ProtectKernelModules=yes",
          "ProtectClock=yes", "ProtectControlGroups=yes", "ProtectProc=invisible",
          "ProcSubset=pid", "PrivateIPC=yes", "PrivateMounts=yes", "ProtectHostname=yes")

pytestmark = pytest.mark.slow


class Manager:
    def __init__(self, proc: subprocess.Popen[bytes], runtime: str) -> None:
        self.proc = proc
        self.runtime = runtime

    def run(self, *argv: str, stdin: str | None = None, check: bool = True
            ) -> subprocess.CompletedProcess[str]:
        done = subprocess.run(
            ["nsenter", "-t", str(self.proc.pid), "-m", "env", f"XDG_RUNTIME_DIR={self.runtime}",
             *argv], input=stdin, capture_output=True, text=True, timeout=90, check=False)
        if check:
            assert done.returncode == 0, f"{argv}: {done.stdout}{done.stderr}"
        return done

    def show(self, unit: str, *props: str) -> dict[str, str]:
        out = self.run("systemctl", "--user", "show", unit, *[f"-p{p}" for p in props]).stdout
        return dict(line.split("=", 1) for line in out.splitlines() if "=" in line)

    def works(self, setting: str) -> bool:
        """Can this manager apply ``setting`` and still leave the notify socket reachable?"""
        done = self.run("systemd-run", "--user", "--wait", "--quiet", "-p", setting,
                        "/bin/test", "-S", f"{self.runtime}/systemd/notify", check=False)
        return done.returncode == 0


@pytest.fixture(scope="module")
def manager() -> Iterator[Manager]:
    if os.geteuid() != 0:
        unavailable("a private systemd manager in a mount namespace needs root")
    for tool in ("unshare", "nsenter", "systemctl", "systemd-run"):
        if shutil.which(tool) is None:
            unavailable(f"{tool} not installed", "apt install systemd util-linux")
    if not Path("/lib/systemd/systemd").exists():
        unavailable("no /lib/systemd/systemd", "apt install systemd")
    runtime = tempfile.mkdtemp(prefix="robotd-test-", dir="/run")
    proc = subprocess.Popen(["unshare", "-m", "--propagation", "private", "sh", str(MANAGER),
                             runtime], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    m = Manager(proc, runtime)
    try:
        def up() -> bool:
            if proc.poll() is not None:
                out = proc.stdout.read().decode() if proc.stdout else ""
                unavailable(f"cannot start a private systemd manager here: {out[:200]}")
            return Path(runtime, "systemd", "private").is_socket()
        wait_for(up, timeout=30)
        yield m
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        shutil.rmtree(runtime, ignore_errors=True)


def sandboxed_unit(manager: Manager, port: int) -> str:
    lines = [line for line in UNIT.read_text().splitlines() if not line.startswith(SYSTEM_ONLY)]
    dropped = [s for s in PROBED if s in lines and not manager.works(s)]
    lines = [line for line in lines if line not in dropped]
    print(f"settings this manager cannot apply, dropped: {dropped or 'none'}")
    text = "\n".join(lines)
    exec_start = (f"ExecStart={ROBOTD} --sim --name sandboxed --listen tcp/127.0.0.1:{port} "
                  "--log-dir /tmp/robotd-logs")
    # The checkout's venv may use a Python under /root (pyenv): readable, still not writable.
    home = "ProtectHome=read-only" if str(Path(os.path.realpath(
        REPO / ".venv/bin/python"))).startswith(("/root", "/home")) else "ProtectHome=yes"
    text = text.replace("ProtectHome=yes", home).replace("[Service]", f"[Service]\n{exec_start}")
    if REPO.resolve().is_relative_to("/tmp"):
        # A checkout under /tmp (CI clones may live there) is hidden by PrivateTmp; the
        # installed daemon lives in /opt, so show the checkout read-only as /opt would be.
        text = text.replace("[Service]", f"[Service]\nBindReadOnlyPaths={REPO.resolve()}")
    return text


def test_robotd_runs_under_the_units_sandbox_and_watchdog(manager: Manager) -> None:
    port = free_port()
    unit = "robotd-test.service"
    text = sandboxed_unit(manager, port)
    for setting in ("MemoryDenyWriteExecute=yes", "SystemCallFilter=@system-service",
                    "RestrictAddressFamilies=AF_UNIX AF_INET AF_INET6 AF_NETLINK",
                    "NoNewPrivileges=yes", "PrivateTmp=yes", "ProtectSystem=strict",
                    "Type=notify", "WatchdogSec=2s"):
        assert setting in text  # what this test is about stays in the unit it runs
    manager.run("sh", "-c", f"cat > {manager.runtime}/systemd/user/{unit}", stdin=text)
    manager.run("systemctl", "--user", "daemon-reload")
    try:
        # Type=notify: `start` returns once READY=1 came, fails if the process died first.
        manager.run("systemctl", "--user", "start", unit)
        odom = Inbox()
        cfg = zenoh.Config()
        cfg.insert_json5("mode", '"client"')
        cfg.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        cfg.insert_json5("scouting/multicast/enabled", "false")
        s = zenoh.open(cfg)
        try:
            _sub = s.declare_subscriber("robot/sandboxed/odom", odom)
            wait_for(lambda: len(odom.items) >= 5)
        finally:
            s.close()

        # Alive after more than two watchdog periods: WATCHDOG=1 keeps coming.
        time.sleep(5.0)
        state = manager.show(unit, "ActiveState", "NRestarts", "StatusText", "MainPID")
        assert state["ActiveState"] == "active", state
        assert state["NRestarts"] == "0", state
        assert "ticks" in state["StatusText"], state

        # The filters really apply to it: seccomp filter mode, no new privileges, no caps.
        proc_status = Path(f"/proc/{state['MainPID']}/status").read_text()
        assert "\nSeccomp:\t2\n" in proc_status
        assert "\nNoNewPrivs:\t1\n" in proc_status
        assert "\nCapBnd:\t0000000000000000\n" in proc_status

        # A control loop that stops ticking is killed by the watchdog and restarted.
        first = state["MainPID"]
        os.kill(int(first), signal.SIGSTOP)
        # Deadlines, not timings: the kill waits out TimeoutStopSec, the restart RestartSec,
        # then a fresh start-up, all slower on a loaded machine.
        wait_for(lambda: manager.show(unit, "NRestarts")["NRestarts"] != "0", timeout=60)
        wait_for(lambda: manager.show(unit, "ActiveState")["ActiveState"] == "active",
                 timeout=60)
        assert manager.show(unit, "MainPID")["MainPID"] != first

        manager.run("systemctl", "--user", "stop", unit)
        done = manager.show(unit, "Result", "ExecMainStatus", "ActiveState")
        assert done == {"Result": "success", "ExecMainStatus": "0", "ActiveState": "inactive"}
    finally:
        manager.run("systemctl", "--user", "stop", unit, check=False)


def test_robotd_runs_with_the_units_proc_view(tmp_path: Path) -> None:
    """ProcSubset=pid and ProtectProc=invisible, which the manager above may not apply, done by
    hand: a procfs with only process directories, mounted in a private mount namespace."""
    if os.geteuid() != 0 or shutil.which("unshare") is None:
        unavailable("mounting a procfs in a private mount namespace needs root and unshare")
    port = free_port()
    script = ('mount -t proc -o subset=pid,hidepid=invisible robotd-test /proc || exit 99; '
              f'test ! -e /proc/cpuinfo || exit 98; exec "$0" --sim --name procview '
              f'--listen tcp/127.0.0.1:{port} --log-dir "$1"')
    proc = subprocess.Popen(["unshare", "-m", "--propagation", "private", "sh", "-c", script,
                             str(ROBOTD), str(tmp_path / "logs")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        odom = Inbox()
        cfg = zenoh.Config()
        cfg.insert_json5("mode", '"client"')
        cfg.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        cfg.insert_json5("scouting/multicast/enabled", "false")

        def ticking() -> bool:
            if proc.poll() is not None:
                err = proc.stderr.read().decode() if proc.stderr else ""
                if proc.returncode in (98, 99) or "unshare failed" in err:
                    unavailable(f"cannot mount a pid-only procfs here ({proc.returncode})")
                raise AssertionError(f"robotd exited {proc.returncode}: {err[-2000:]}")
            return len(odom.items) >= 5

        def connected() -> zenoh.Session | None:
            if proc.poll() is not None:
                ticking()
            try:
                return zenoh.open(cfg)
            except zenoh.ZError:
                return None

        s = wait_for(connected, timeout=30, step=0.2)
        try:
            _sub = s.declare_subscriber("robot/procview/odom", odom)
            wait_for(ticking, timeout=30)
        finally:
            s.close()
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    assert proc.returncode == 0
