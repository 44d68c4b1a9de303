"""The page in headless Chromium against the real console server and a recording command port.

What exactly the page sends for each gesture: the joystick by touch (CDP) and by mouse, the
arrow keys, a hidden page, the buttons, a tap and a drag on the map, a wrong token, a flood.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from .browser import (
    HIDE,
    LAPTOP,
    PHONE,
    RECORD_SOCKETS,
    SHOW,
    Mouse,
    Touch,
    chromium,
    field,
    map_point,
    pad_of,
)
from .fakes import FakePort, Served, make_settings, serve_console, wait_for

TOKEN = "page-token-0123456789"


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    with chromium() as b:
        yield b


@pytest.fixture
def console() -> Iterator[Served]:
    with serve_console(make_settings(TOKEN)) as served:
        yield served


def open_page(browser: Any, served: Served, device: dict[str, Any], token: str = TOKEN) -> Any:
    context = browser.new_context(**device)
    context.add_init_script(RECORD_SOCKETS)
    page = context.new_page()
    page.goto(served.url + f"#token={token}")
    return page


def connected(page: Any) -> None:
    wait_for(lambda: field(page, "socket").inner_text() == "connected")


def since(port: FakePort, n: int) -> list[tuple[Any, ...]]:
    return [c for c in port.calls[n:] if c[0] != "reject"]


def test_touch_joystick_streams_while_held_and_stops_on_release(browser: Any,
                                                                console: Served) -> None:
    page = open_page(browser, console, PHONE)
    connected(page)
    assert page.evaluate("location.hash") == ""  # the token left the address bar
    pad, finger, port = pad_of(page, "joystick"), Touch(page), console.port
    finger.down(pad.x, pad.y)
    finger.move(*pad.at(0.0, 0.5))
    held = len(port.calls)
    wait_for(lambda: sum(c[0] == "cmd_vel" for c in port.calls[held:]) >= 5)  # held still
    linear, angular = port.calls[-1][2:]
    assert linear == pytest.approx(0.25, abs=0.02) and angular == pytest.approx(0.0, abs=0.05)
    assert {c[1] for c in port.calls} == {"web"}
    finger.up()
    wait_for(lambda: port.calls[-1] == ("stop", "web"))
    n = len(port.calls)
    page.wait_for_function("document.querySelector('#joystick.held') === null")
    page.evaluate("new Promise(r => setTimeout(r, 400))")  # the page's own clock, not the test's
    assert since(port, n) == []  # nothing after the stop
    page.context.close()


def test_the_joysticks_full_scale_follows_a_live_change_of_the_limits(
        browser: Any, console: Served) -> None:
    """The page kept the welcome's limits: raised live from 0.5 to 1.0 m/s, full deflection
    still sent 0.5; lowered, the outer part of the stick's travel did nothing."""
    from robotd.config import Settings

    page = open_page(browser, console, PHONE)
    connected(page)
    pad, finger, port = pad_of(page, "joystick"), Touch(page), console.port

    def full_forward() -> float:
        finger.down(pad.x, pad.y)
        finger.move(*pad.at(0.0, 1.0))
        n = len(port.calls)
        wait_for(lambda: sum(c[0] == "cmd_vel" for c in port.calls[n:]) >= 3)
        linear = port.calls[-1][2]
        finger.up()
        wait_for(lambda: port.calls[-1] == ("stop", "web"))
        return linear

    assert full_forward() == pytest.approx(0.5, abs=0.02)
    data = port.settings.model_dump()
    data["controller"]["limits"]["linear"]["max_velocity"] = 1.0
    data["controller"]["limits"]["linear"]["min_velocity"] = None
    port.settings = Settings.model_validate(data)  # a live change, as robotctl gains set
    joystick = page.get_by_label("joystick", exact=True)  # told with the next tick
    wait_for(lambda: joystick.get_attribute("data-max-linear") == "1")
    assert full_forward() == pytest.approx(1.0, abs=0.04)
    data["controller"]["limits"]["linear"]["max_velocity"] = None  # no limit: it kept 1.0
    port.settings = Settings.model_validate(data)
    wait_for(lambda: joystick.get_attribute("data-max-linear") == "0.3")
    assert full_forward() == pytest.approx(0.3, abs=0.02)
    page.context.close()


def test_mouse_joystick_and_arrow_keys(browser: Any, console: Served) -> None:
    page = open_page(browser, console, LAPTOP)
    connected(page)
    pad, mouse, port = pad_of(page, "joystick"), Mouse(page), console.port
    mouse.down(pad.x, pad.y)
    mouse.move(*pad.at(-0.5, 0.0))
    held = len(port.calls)
    wait_for(lambda: sum(c[0] == "cmd_vel" for c in port.calls[held:]) >= 2)
    assert port.calls[-1][2] == pytest.approx(0.0, abs=0.02)
    assert port.calls[-1][3] == pytest.approx(2.0, abs=0.2)  # half of 4 rad/s, to the left
    mouse.up()
    wait_for(lambda: port.calls[-1] == ("stop", "web"))
    n = len(port.calls)
    page.keyboard.down("ArrowUp")
    wait_for(lambda: sum(c[0] == "cmd_vel" for c in since(port, n)) >= 3)
    assert port.calls[-1][2:] == (0.25, 0.0)
    page.keyboard.up("ArrowUp")
    wait_for(lambda: port.calls[-1] == ("stop", "web"))
    page.context.close()


def test_hiding_the_page_stops_it_while_the_finger_is_still_down(browser: Any,
                                                                 console: Served) -> None:
    page = open_page(browser, console, PHONE)
    connected(page)
    pad, finger, port = pad_of(page, "joystick"), Touch(page), console.port
    finger.down(pad.x, pad.y)
    finger.move(*pad.at(0.3, 0.6))
    wait_for(lambda: sum(c[0] == "cmd_vel" for c in port.calls) >= 3)
    before = len(port.calls)
    page.evaluate(HIDE)
    wait_for(lambda: port.calls[-1] == ("stop", "web"))
    finger.move(*pad.at(0.0, 0.9))  # still touching, still moving: nothing more is sent
    page.evaluate("new Promise(r => setTimeout(r, 400))")
    after_hide = [c for c in since(port, before) if c[0] != "cmd_vel"]
    assert after_hide == [("stop", "web")]  # one stop, then nothing
    assert port.calls[-1] == ("stop", "web")
    finger.up()
    page.context.close()


PAGEHIDE = "window.dispatchEvent(new PageTransitionEvent('pagehide'))"


def test_hiding_with_an_arrow_key_held_and_the_space_bar_each_send_one_stop(
        browser: Any, console: Served) -> None:
    page = open_page(browser, console, LAPTOP)
    connected(page)
    port = console.port
    page.keyboard.down("ArrowUp")
    wait_for(lambda: sum(c[0] == "cmd_vel" for c in port.calls) >= 2)
    before = len(port.calls)
    page.evaluate(HIDE)
    wait_for(lambda: port.calls[-1] == ("stop", "web"))
    page.evaluate(PAGEHIDE)  # closing a tab: hidden first, then pagehide
    page.evaluate("new Promise(r => setTimeout(r, 400))")
    assert [c for c in since(port, before) if c[0] != "cmd_vel"] == [("stop", "web")]
    assert port.calls[-1] == ("stop", "web")  # the key still down streams nothing
    page.keyboard.up("ArrowUp")
    page.evaluate(SHOW)
    page.keyboard.down("ArrowUp")
    wait_for(lambda: port.calls[-1][0] == "cmd_vel")
    before = len(port.calls)
    page.evaluate(PAGEHIDE)  # a pagehide with no visibilitychange before it stops too
    wait_for(lambda: port.calls[-1] == ("stop", "web"))
    page.evaluate("new Promise(r => setTimeout(r, 400))")
    assert [c for c in since(port, before) if c[0] != "cmd_vel"] == [("stop", "web")]
    page.keyboard.up("ArrowUp")
    n = len(port.calls)
    page.keyboard.press(" ")  # nothing held: the space bar still says stop, once
    wait_for(lambda: len(since(port, n)) >= 1)
    page.evaluate("new Promise(r => setTimeout(r, 400))")
    assert since(port, n) == [("stop", "web")]
    page.context.close()


def test_buttons_and_map_goals(browser: Any, console: Served) -> None:
    page = open_page(browser, console, PHONE)
    connected(page)
    port = console.port
    page.get_by_role("button", name="E-STOP", exact=True).tap()
    wait_for(lambda: ("estop", "web", "E-STOP button of the web console") in port.calls)
    wait_for(lambda: field(page, "estop").inner_text().startswith("LATCHED"))
    page.get_by_role("button", name="Release", exact=True).tap()
    wait_for(lambda: ("release", "web", "page 127.0.0.1") in port.calls)
    # the presses it saw (the tap's pointerdown and its click: two), refused if more since
    assert port.release_presses == [sum(c[0] == "estop" for c in port.calls)]
    wait_for(lambda: field(page, "estop").inner_text() == "released")
    x, y = map_point(page, 0.4, -0.3)
    page.touchscreen.tap(x, y)
    go = page.get_by_role("button", name="Go", exact=True)
    go.wait_for()  # proposed, not sent: a goal has no deadman
    page.evaluate("new Promise(r => setTimeout(r, 200))")
    assert not any(c[0] == "goal" for c in port.calls)
    go.tap()
    goal = wait_for(lambda: next((c for c in port.calls if c[0] == "goal"), None))
    ppm = float(page.get_by_label("map", exact=True).get_attribute("data-ppm"))
    assert goal[2] == pytest.approx(0.4, abs=2 / ppm) and goal[3] == pytest.approx(-0.3,
                                                                                  abs=2 / ppm)
    assert goal[4] is None  # a tap leaves the heading free
    n = len(port.calls)
    finger = Touch(page)
    finger.down(*map_point(page, 0.0, 0.5))
    finger.move(*map_point(page, 0.0, 0.8))  # drag towards +y: heading pi/2
    finger.up()
    # Clicked: Chromium takes a tap within a few ms of a CDP touch drag for no click (after a
    # human's pause, 0.5 s, it does).
    go.click()
    goal = wait_for(lambda: next((c for c in port.calls[n:] if c[0] == "goal"), None))
    assert goal[2] == pytest.approx(0.0, abs=2 / ppm) and goal[4] == pytest.approx(1.5708,
                                                                                  abs=0.05)
    page.context.close()


def test_a_swipe_on_the_map_sends_no_goal(browser: Any, console: Served) -> None:
    """The page is taller than a phone's screen: a swipe up on the map to scroll sent the
    robot to where the finger landed, with the swipe's direction as its heading."""
    page = open_page(browser, console, PHONE)
    connected(page)
    port = console.port
    finger = Touch(page)
    finger.down(*map_point(page, 0.0, -0.4))
    finger.move(*map_point(page, 0.0, 0.2))
    finger.up()
    bar = page.locator("#goalbar")
    bar.wait_for()
    assert "go to (" in bar.inner_text()
    page.get_by_role("button", name="cancel the goal", exact=True).click()  # as Go above
    bar.wait_for(state="hidden")
    page.evaluate("new Promise(r => setTimeout(r, 300))")
    assert not any(c[0] == "goal" for c in port.calls)
    finger.down(*map_point(page, 0.3, 0.0))  # proposed, then the page hides: nothing to Go
    finger.up()
    bar.wait_for()
    page.evaluate(HIDE)
    bar.wait_for(state="hidden")
    page.context.close()


def test_a_wrong_token_is_refused_then_the_right_one_kept(browser: Any,
                                                         console: Served) -> None:
    page = open_page(browser, console, PHONE, token="wrong-token-0123456789")
    dialog = page.get_by_role("dialog")
    dialog.wait_for()
    assert "That token was refused" in dialog.inner_text()
    assert "wrong or missing token" in field(page, "socket").inner_text()
    pad, finger = pad_of(page, "joystick"), Touch(page)
    finger.down(pad.x, pad.y)
    finger.move(*pad.at(0.0, 0.8))
    finger.up()
    assert console.port.motion() == []
    page.keyboard.press("Escape")  # dismissed: it had never come back without a reload
    dialog.wait_for(state="hidden")
    page.get_by_role("button", name="Enter token").click()
    dialog.wait_for()
    page.get_by_label("token").fill(TOKEN)
    page.get_by_role("button", name="Connect").click()
    connected(page)
    assert page.get_by_role("button", name="Enter token").is_hidden()
    page.reload()
    connected(page)  # kept by the page: asked once
    page.context.close()


def test_a_flooding_page_is_disconnected_with_the_reason_shown(browser: Any,
                                                               console: Served) -> None:
    calm = open_page(browser, console, LAPTOP)
    page = open_page(browser, console, PHONE)
    connected(calm)
    connected(page)
    page.evaluate("""() => {
        const ws = window.__sockets[window.__sockets.length - 1];
        for (let i = 0; i < 1000; i++) ws.send(JSON.stringify({type: "stop"}));
    }""")
    wait_for(lambda: "flood: more than 100 messages in 1 s" in field(page, "socket").inner_text())
    assert console.port.motion() == []
    assert field(calm, "socket").inner_text() == "connected"
    n = len(console.port.calls)
    calm.keyboard.down("ArrowUp")
    wait_for(lambda: any(c[0] == "cmd_vel" for c in console.port.calls[n:]))
    calm.keyboard.up("ArrowUp")
    connected(page)  # it reconnects by itself
    calm.context.close()
    page.context.close()


FAKE_GAMEPAD = """
window.__pad = { connected: true, axes: [0, 0, 0, 0], buttons: [{ pressed: false },
                 { pressed: false }] };
navigator.getGamepads = () => [window.__pad];
"""


def gamepad_held_forward(browser: Any, console: Served) -> Any:
    """A laptop's page with a stand-in gamepad, its stick held forward at 0.6."""
    context = browser.new_context(**LAPTOP)
    context.add_init_script(RECORD_SOCKETS)
    context.add_init_script(FAKE_GAMEPAD)
    page = context.new_page()
    page.goto(console.url + f"#token={TOKEN}")
    connected(page)
    page.evaluate("window.__pad.axes[1] = -0.6; "
                  "window.dispatchEvent(new Event('gamepadconnected'))")
    return page


def test_a_gamepad_drives_and_its_button_1_is_estop(browser: Any, console: Served) -> None:
    page, port = gamepad_held_forward(browser, console), console.port
    wait_for(lambda: port.calls and port.calls[-1][:3] == ("cmd_vel", "web", 0.3))
    page.evaluate("window.__pad.axes[1] = 0.05")  # back inside the dead zone
    wait_for(lambda: port.calls[-1] == ("stop", "web"))
    page.evaluate("window.__pad.buttons[1].pressed = true")
    wait_for(lambda: any(c[0] == "estop" for c in port.calls))
    page.context.close()


def test_a_held_gamepad_stick_does_not_drive_a_hidden_page(browser: Any,
                                                            console: Served) -> None:
    page, port = gamepad_held_forward(browser, console), console.port
    wait_for(lambda: sum(c[0] == "cmd_vel" for c in port.calls) >= 2)
    before = len(port.calls)
    page.evaluate(HIDE)  # the stick is still held forward
    wait_for(lambda: port.calls[-1] == ("stop", "web"))
    page.evaluate("new Promise(r => setTimeout(r, 400))")  # four polls of the gamepad
    assert [c for c in since(port, before) if c[0] != "cmd_vel"] == [("stop", "web")]
    assert port.calls[-1] == ("stop", "web")
    page.evaluate("window.__pad.buttons[1].pressed = true")  # its E-STOP still goes out
    wait_for(lambda: any(c[0] == "estop" for c in port.calls))
    page.context.close()


def test_a_stick_held_through_a_dropped_socket_drives_only_after_it_was_centred(
        browser: Any, console: Served) -> None:
    page, port = gamepad_held_forward(browser, console), console.port
    wait_for(lambda: sum(c[0] == "cmd_vel" for c in port.calls) >= 2)
    page.evaluate("window.__sockets.at(-1).close()")
    wait_for(lambda: field(page, "socket").inner_text().startswith("closed"))
    connected(page)  # it reconnects by itself, the stick still forward
    n = len(port.calls)
    page.evaluate("new Promise(r => setTimeout(r, 400))")  # four polls of the gamepad
    assert [c for c in since(port, n) if c[0] == "cmd_vel"] == []
    for wobble in (-0.12, -0.6, -0.14, -0.6):  # about the dead zone's edge: no gesture
        page.evaluate(f"window.__pad.axes[1] = {wobble}")
        page.evaluate("new Promise(r => setTimeout(r, 250))")
    assert [c for c in since(port, n) if c[0] == "cmd_vel"] == []
    page.evaluate("window.__pad.axes[1] = -0.05")  # centred: the next push is a new gesture
    page.evaluate("new Promise(r => setTimeout(r, 250))")
    page.evaluate("window.__pad.axes[1] = -0.6")
    wait_for(lambda: port.calls[-1][:3] == ("cmd_vel", "web", 0.3))
    page.evaluate("window.__sockets.at(-1).close()")  # again, and a worn stick's centre
    wait_for(lambda: field(page, "socket").inner_text().startswith("closed"))
    connected(page)
    n = len(port.calls)
    page.evaluate("window.__pad.axes[1] = -0.13")  # beyond STICK_REARM, but at rest there
    page.evaluate("new Promise(r => setTimeout(r, 800))")  # for more than 5 polls
    assert [c for c in since(port, n) if c[0] == "cmd_vel"] == []
    page.evaluate("window.__pad.axes[1] = -0.6")
    wait_for(lambda: port.calls[-1][:3] == ("cmd_vel", "web", 0.3))
    page.context.close()


def test_a_control_held_through_an_estop_moves_nothing_when_it_is_released(
        browser: Any, console: Served) -> None:
    page = open_page(browser, console, LAPTOP)
    connected(page)
    pad, mouse, port = pad_of(page, "joystick"), Mouse(page), console.port
    mouse.down(pad.x, pad.y)
    mouse.move(*pad.at(0.0, 0.8))
    page.keyboard.down("ArrowUp")  # a key held too: its auto-repeat is no new press
    wait_for(lambda: sum(c[0] == "cmd_vel" for c in port.calls) >= 2)
    console.call(port.estop, "zenoh", "latched from elsewhere")
    wait_for(lambda: field(page, "estop").inner_text().startswith("LATCHED"))
    console.call(port.release, "zenoh")
    wait_for(lambda: field(page, "estop").inner_text() == "released")
    n = len(port.calls)
    mouse.move(*pad.at(0.1, 0.9))  # still held, still moving
    page.evaluate("new Promise(r => setTimeout(r, 400))")
    assert [c for c in since(port, n) if c[0] == "cmd_vel"] == []
    page.keyboard.up("ArrowUp")
    mouse.up()
    page.context.close()


def test_a_press_on_the_map_cut_by_a_hide_sends_no_goal_when_it_lifts(browser: Any,
                                                                      console: Served) -> None:
    page = open_page(browser, console, LAPTOP)
    connected(page)
    port, mouse = console.port, Mouse(page)
    mouse.down(*map_point(page, 0.5, 0.0))
    page.evaluate(HIDE)
    page.evaluate(SHOW)
    mouse.up()  # the press it began before the hide
    page.evaluate("new Promise(r => setTimeout(r, 300))")
    assert not any(c[0] in ("goal", "stop") for c in port.calls)  # idle: its hide says nothing
    page.context.close()


def test_an_estop_pressed_while_disconnected_says_it_was_not_sent(browser: Any,
                                                                 console: Served) -> None:
    page = open_page(browser, console, LAPTOP)
    connected(page)
    page.evaluate("window.__sockets.at(-1).close()")
    wait_for(lambda: field(page, "socket").inner_text().startswith("closed"))
    page.get_by_role("button", name="E-STOP", exact=True).click()
    assert "estop NOT SENT: disconnected" in field(page, "verdict").inner_text()
    alert = page.get_by_role("alert")
    assert "E-STOP NOT SENT" in alert.inner_text()
    connected(page)  # back: nothing was queued to latch it later
    page.evaluate("new Promise(r => setTimeout(r, 300))")
    assert not any(c[0] == "estop" for c in console.port.calls)
    assert "E-STOP NOT SENT" in alert.inner_text()  # a reconnect had wiped it
    alert.click()  # seen: dismissed
    alert.wait_for(state="hidden")
    page.context.close()


def test_a_mouse_held_joystick_lets_go_when_the_window_loses_focus(browser: Any,
                                                                   console: Served) -> None:
    """Alt-Tab with the mouse on the joystick: the window stays visible, the mouse-up goes to
    another window, and the stream went on at the last deflection."""
    page = open_page(browser, console, LAPTOP)
    connected(page)
    pad, mouse, port = pad_of(page, "joystick"), Mouse(page), console.port
    mouse.down(pad.x, pad.y)
    mouse.move(*pad.at(0.0, 0.5))
    wait_for(lambda: sum(c[0] == "cmd_vel" for c in port.calls) >= 2)
    page.evaluate("window.dispatchEvent(new Event('blur'))")
    wait_for(lambda: port.calls[-1] == ("stop", "web"))
    n = len(port.calls)
    page.evaluate("new Promise(r => setTimeout(r, 400))")
    assert since(port, n) == []
    mouse.up()
    page.context.close()


def test_a_hidden_page_stops_only_what_it_set_going(browser: Any, console: Served) -> None:
    """An idle page that was hidden (a phone locked while watching) sent a stop, which ended
    another source's goal; a page whose own goal runs still stops it, unless someone else
    commanded the robot since."""
    page = open_page(browser, console, PHONE)
    connected(page)
    port = console.port
    page.evaluate(HIDE)
    page.evaluate(SHOW)
    page.evaluate("new Promise(r => setTimeout(r, 300))")
    assert since(port, 0) == []
    page.touchscreen.tap(*map_point(page, 0.5, 0.0))
    page.get_by_role("button", name="Go", exact=True).tap()
    wait_for(lambda: any(c[0] == "goal" for c in port.calls))
    page.evaluate(HIDE)
    wait_for(lambda: port.calls[-1] == ("stop", "web"))
    # Its goal again, then robotctl's: hidden now, the page's stop would end robotctl's goal.
    page.evaluate(SHOW)
    page.touchscreen.tap(*map_point(page, 0.5, 0.0))
    page.get_by_role("button", name="Go", exact=True).tap()
    wait_for(lambda: port.calls[-1][0] == "goal")
    port.goal("bus", 3.0, 0.0, None)
    n = len(port.calls)
    page.evaluate(HIDE)
    page.evaluate(SHOW)
    page.touchscreen.tap(*map_point(page, 0.5, 0.0))  # after the stop on the same socket
    page.get_by_role("button", name="Go", exact=True).tap()
    wait_for(lambda: any(c[:2] == ("goal", "web") for c in port.calls[n:]))
    assert ("stop", "web") not in port.calls[n:]
    page.context.close()


def test_an_estop_no_tick_confirms_is_said_unconfirmed(browser: Any, console: Served) -> None:
    """Sent is not done: a socket can take the E-STOP and die (Wi-Fi lost, no FIN)."""
    port = console.port
    recorded: list[Any] = []
    port.estop = lambda source, reason=None: recorded.append((source, reason))  # type: ignore[method-assign]
    page = open_page(browser, console, LAPTOP)
    connected(page)
    page.get_by_role("button", name="E-STOP", exact=True).click()
    wait_for(lambda: "E-STOP NOT CONFIRMED" in field(page, "verdict").inner_text())
    assert recorded  # it went out; nothing latched
    # Said where a phone shows it, beside the buttons: the status panel is below the fold.
    alert = page.get_by_role("alert")
    assert "E-STOP NOT CONFIRMED" in alert.inner_text()
    assert alert.bounding_box()["y"] < page.get_by_role(
        "button", name="E-STOP", exact=True).bounding_box()["y"] + 200
    page.context.close()


@pytest.fixture
def silent_console() -> Iterator[Served]:
    with serve_console(make_settings(TOKEN), tick=False) as served:
        yield served


def test_a_socket_that_carries_nothing_is_dropped_and_reopened(browser: Any,
                                                               silent_console: Served) -> None:
    """The browser keeps a socket open for minutes on a dead network: the page had shown
    `connected` and the last e-stop state for as long."""
    page = open_page(browser, silent_console, LAPTOP)
    connected(page)
    wait_for(lambda: "no message for 1.5 s" in field(page, "socket").inner_text())
    assert field(page, "estop").inner_text() == "unknown"
    assert field(page, "mode").inner_text() == "unknown"  # not the last tick's, as if live
    assert "offline" in page.evaluate("document.body.className")
    connected(page)  # a new socket
    wait_for(lambda: page.evaluate("window.__sockets.length") >= 2)
    page.context.close()
