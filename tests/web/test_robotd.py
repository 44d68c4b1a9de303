"""The page in headless Chromium against a real ``robotd --sim --web 127.0.0.1:PORT`` process.

The robot's motion is watched where any client would see it: the daemon's ``odom`` on the
Zenoh bus. Stopping times are robot time: the odom stamps of the daemon's ticks (Unix time), from
the moment the page saw the finger lift (its event's time stamp, the same system clock).
"""

from __future__ import annotations

import json
import math
import os
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import pick_free_port
from tests.daemon.harness import Client, running_daemon
from tests.daemon_harness import Robotd

from .browser import (
    HIDE,
    LAPTOP,
    PHONE,
    RECORD_RELEASE,
    SHOW,
    Mouse,
    Touch,
    chromium,
    field,
    map_point,
    pad_of,
)
from .fakes import wait_for

TOKEN = "robotd-web-test-token-0123"
STOP_WITHIN = 0.5  # s of robot time from release to standstill
STILL = 0.02  # m/s: standing still (one encoder count per 0.1 s tick is 5.5 mm/s)
DEFLECTION = 0.2  # of the joystick's full scale: 0.1 m/s with the default limits
MOVED = 0.1  # m: far enough that the wheels are past their start-up overshoot


@dataclass
class Robot:
    daemon: Robotd
    client: Client
    url: str

    def odom(self) -> dict[str, Any]:
        return self.client.rec["odom"].latest()

    def odoms_after(self, stamp: float) -> list[dict[str, Any]]:
        return [o for _, o in self.client.rec["odom"].snapshot() if o["stamp"] > stamp]

    def still(self) -> dict[str, Any]:
        """The latest odom once the last three stood still (no encoder count changed): where
        a test that expects no motion starts from. On a pytest-xdist worker the test before
        may have left the robot coasting."""
        def settled() -> dict[str, Any] | None:
            recent = [o for _, o in self.client.rec["odom"].snapshot()][-3:]
            if len(recent) == 3 and all(o["v"] == 0.0 and o["w"] == 0.0 for o in recent):
                return recent[-1]
            return None

        return wait_for(settled, 10)

    def moved_from(self, start: dict[str, Any]) -> float:
        now = self.odom()
        return math.hypot(now["x"] - start["x"], now["y"] - start["y"])

    def assert_stops(self, stamp: float) -> None:
        """Standing still within STOP_WITHIN of robot time after ``stamp``."""
        def still() -> dict[str, Any] | None:
            return next((o for o in self.odoms_after(stamp)
                         if abs(o["v"]) < STILL and abs(o["w"]) < 10 * STILL), None)

        took = wait_for(still, 10)["stamp"] - stamp
        ticks = "; ".join(f"{o['stamp'] - stamp:+.3f} s v={o['v']:.3f} {o['mode']}"
                          for o in self.odoms_after(stamp - 0.1)[:10])
        assert took <= STOP_WITHIN, f"still after {took:.3f} s: {ticks}"

    def robot_time_passes(self, seconds: float) -> list[dict[str, Any]]:
        """Wait until odom stamps span ``seconds`` more robot time; the ticks seen meanwhile."""
        start = self.odom()["stamp"]
        wait_for(lambda: self.odom()["stamp"] >= start + seconds, 10 + seconds)
        return self.odoms_after(start)


@pytest.fixture(scope="module")
def robot(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Robot]:
    tmp = tmp_path_factory.mktemp("robotd-web")
    config = tmp / "robotd.toml"
    config.write_text(f'[web]\ntoken = "{TOKEN}"\n')
    port = pick_free_port()
    with running_daemon(tmp, "/dev/null", "--sim", "--config", str(config),
                        "--web", f"127.0.0.1:{port}") as (daemon, client):
        url = f"http://127.0.0.1:{port}/"

        def served() -> bool:
            try:
                with urllib.request.urlopen(url, timeout=2) as r:
                    return r.status == 200
            except OSError:
                return False

        wait_for(served, 20)
        yield Robot(daemon, client, url)
        assert daemon.proc is not None and daemon.proc.poll() is None, daemon.stderr()


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    with chromium() as b:
        yield b


def open_page(browser: Any, robot: Robot, device: dict[str, Any], token: str = TOKEN) -> Any:
    page = browser.new_context(**device).new_page()
    page.add_init_script(RECORD_RELEASE)
    page.goto(robot.url + f"#token={token}")
    return page


def ready(page: Any) -> None:
    wait_for(lambda: field(page, "socket").inner_text() == "connected", 20)
    wait_for(lambda: field(page, "link").inner_text() == "up", 20)


def drive_and_release(robot: Robot, page: Any, hand: Touch | Mouse) -> None:
    """Hold the joystick forward until the robot has moved; release: it stops."""
    pad = pad_of(page, "joystick")
    start = robot.odom()
    hand.down(pad.x, pad.y)
    hand.move(*pad.at(0.0, DEFLECTION))
    wait_for(lambda: robot.moved_from(start) > MOVED, 20)
    page.evaluate("window.__releasedAt = null")
    hand.up()
    released = wait_for(lambda: page.evaluate("window.__releasedAt")) / 1000
    robot.assert_stops(released)


def screenshot(page: Any, tmp: Path, name: str) -> None:
    """The whole page as a PNG: into $ROBOTD_WEB_SCREENSHOTS (the docs' pictures) if set."""
    shot = Path(os.environ.get("ROBOTD_WEB_SCREENSHOTS", tmp)) / name
    page.screenshot(path=str(shot), full_page=True)
    assert shot.stat().st_size > 10_000


def test_status_reads_link_up(browser: Any, robot: Robot) -> None:
    page = open_page(browser, robot, PHONE)
    ready(page)
    assert field(page, "name").inner_text() == "bot"
    assert "p50" in field(page, "lateness").inner_text()
    page.context.close()


def test_touch_drag_moves_the_robot_and_release_stops_it(browser: Any, robot: Robot) -> None:
    page = open_page(browser, robot, PHONE)
    ready(page)
    before = robot.odom()
    drive_and_release(robot, page, Touch(page))
    after = robot.odom()
    heading = math.atan2(after["y"] - before["y"], after["x"] - before["x"])
    assert abs(math.remainder(heading - before["theta"], math.tau)) < 0.3  # it went forward
    page.context.close()


def test_mouse_drag_moves_the_robot_and_release_stops_it(browser: Any, robot: Robot,
                                                         tmp_path: Path) -> None:
    page = open_page(browser, robot, LAPTOP)
    ready(page)
    drive_and_release(robot, page, Mouse(page))
    screenshot(page, tmp_path, "web-laptop.png")
    page.context.close()


def test_estop_latches_and_release_lets_it_drive_again(browser: Any, robot: Robot) -> None:
    page = open_page(browser, robot, PHONE)
    ready(page)
    page.get_by_role("button", name="E-STOP", exact=True).tap()
    wait_for(lambda: field(page, "estop").inner_text().startswith("LATCHED"))
    pad, finger = pad_of(page, "joystick"), Touch(page)
    start = robot.odom()
    finger.down(pad.x, pad.y)
    finger.move(*pad.at(0.0, 0.8))
    ticks = robot.robot_time_passes(1.5)
    finger.up()
    assert max(math.hypot(o["x"] - start["x"], o["y"] - start["y"]) for o in ticks) < 0.002
    assert "refused" in field(page, "verdict").inner_text()
    page.get_by_role("button", name="Release", exact=True).tap()
    wait_for(lambda: field(page, "estop").inner_text() == "released")
    drive_and_release(robot, page, finger)
    page.context.close()


def test_hiding_the_page_stops_the_robot(browser: Any, robot: Robot) -> None:
    page = open_page(browser, robot, PHONE)
    ready(page)
    pad, finger = pad_of(page, "joystick"), Touch(page)
    start = robot.odom()
    finger.down(pad.x, pad.y)
    finger.move(*pad.at(0.0, DEFLECTION))
    wait_for(lambda: robot.moved_from(start) > MOVED, 20)
    hidden = page.evaluate(HIDE) / 1000  # the finger stays down
    robot.assert_stops(hidden)
    still = robot.odom()
    ticks = robot.robot_time_passes(1.0)
    assert max(math.hypot(o["x"] - still["x"], o["y"] - still["y"]) for o in ticks) < 0.005
    finger.up()
    page.evaluate(SHOW)
    page.context.close()


def test_a_tap_on_the_map_reaches_that_goal(browser: Any, robot: Robot,
                                            tmp_path: Path) -> None:
    page = open_page(browser, robot, PHONE)
    ready(page)
    here = robot.odom()
    goal = (here["x"] + 0.4, here["y"] - 0.3)
    x, y = map_point(page, *goal)
    box = page.get_by_label("map", exact=True).bounding_box()
    assert box["x"] < x < box["x"] + box["width"] and box["y"] < y < box["y"] + box["height"]
    page.touchscreen.tap(x, y)
    page.get_by_role("button", name="Go", exact=True).tap()
    ppm = float(page.get_by_label("map", exact=True).get_attribute("data-ppm"))
    sent = wait_for(lambda: robot.odom()["goal"], 10)
    assert math.hypot(sent["x"] - goal[0], sent["y"] - goal[1]) < 2 / ppm
    page.wait_for_timeout(1500)  # a moment of the trail for the picture only
    screenshot(page, tmp_path, "web-phone.png")

    def arrived() -> bool:
        o = robot.odom()
        return o["goal"] is None and math.hypot(o["x"] - sent["x"], o["y"] - sent["y"]) < 0.03

    wait_for(arrived, 30)
    page.context.close()


def test_a_wrong_token_is_refused(browser: Any, robot: Robot) -> None:
    page = open_page(browser, robot, PHONE, token="not-the-token-at-all-0123")
    page.get_by_role("dialog").wait_for()
    assert "wrong or missing token" in field(page, "socket").inner_text()
    pad, finger = pad_of(page, "joystick"), Touch(page)
    start = robot.still()
    finger.down(pad.x, pad.y)
    finger.move(*pad.at(0.0, 0.8))
    ticks = robot.robot_time_passes(1.0)
    finger.up()
    assert max(math.hypot(o["x"] - start["x"], o["y"] - start["y"]) for o in ticks) < 0.002
    rejected = robot.client.events_since(0, "rejected")
    assert any("wrong or missing token" in e["text"] for e in rejected), rejected
    page.context.close()


def test_the_token_is_kept_out_of_the_config_query(robot: Robot) -> None:
    ok, reply = robot.client.config()
    assert ok and reply["config"]["web"]["token"] == "**********"
    assert TOKEN not in json.dumps(reply)  # a viewer on the bus cannot read it to drive


def test_bad_input_on_the_socket_moves_nothing(robot: Robot) -> None:
    """Plain WebSocket clients against the real daemon: refused, closed, counted, still."""
    import json

    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    ws_url = robot.url.replace("http://", "ws://") + "ws"
    start = robot.still()
    with connect(ws_url) as ws:
        ws.send(json.dumps({"type": "hello", "token": TOKEN}))
        assert json.loads(ws.recv(5))["type"] == "welcome"
        for raw in ('{"type": "cmd_vel", "linear": NaN, "angular": 0}', "[]",
                    '{"type": "cmd_vel", "linear": 9e999, "angular": 0}'):
            ws.send(raw)
        with pytest.raises(ConnectionClosed) as big:
            ws.send(json.dumps({"type": "cmd_vel", "linear": 0.3, "angular": 0.0,
                                "pad": "x" * 5000}))
            while True:
                ws.recv(5)
    assert big.value.rcvd is not None and big.value.rcvd.code == 1009
    with connect(ws_url) as ws, pytest.raises(ConnectionClosed) as flood:
        ws.send(json.dumps({"type": "hello", "token": TOKEN}))
        for _ in range(5000):  # bounded; closed after the 101st message within 1 s
            ws.send('{"type": "stop"}')
        while True:
            ws.recv(5)
    # the message gate's close frame, or the byte gate's drop when one read held the burst
    rcvd = flood.value.rcvd
    assert rcvd is None or rcvd.reason.startswith("flood")
    ticks = robot.robot_time_passes(1.0)
    assert max(math.hypot(o["x"] - start["x"], o["y"] - start["y"]) for o in ticks) < 0.002
    texts = [e["text"] for e in robot.client.events_since(0, "rejected")
             if e.get("data", {}).get("source") == "web"]
    for expected in ("NaN is not a finite number", "expected a JSON object", "larger than 4096",
                     "flood: more than 100 messages in 1 s" if rcvd is not None else
                     "flood: more than 32768 bytes in 1 s"):
        assert any(expected in t for t in texts), (expected, texts)
