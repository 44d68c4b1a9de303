"""Headless Chromium (Debian's package) driven by Playwright, and the gestures the tests need.

Playwright's touchscreen only taps, so touch drags go through CDP ``Input.dispatchTouchEvent``;
mouse drags go through Playwright's mouse.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

CHROMIUM = Path("/usr/bin/chromium")
PHONE = {"viewport": {"width": 390, "height": 844}, "device_scale_factor": 2,
         "is_mobile": True, "has_touch": True}
LAPTOP = {"viewport": {"width": 1280, "height": 800}}

# Every socket the page opens, so that a test can misuse the page's own (a flood from it).
RECORD_SOCKETS = """
(() => {
  const Native = window.WebSocket;
  window.__sockets = [];
  window.WebSocket = function (...args) {
    const ws = new Native(...args);
    window.__sockets.push(ws);
    return ws;
  };
  window.WebSocket.prototype = Native.prototype;
  Object.assign(window.WebSocket, { CONNECTING: 0, OPEN: 1, CLOSING: 2, CLOSED: 3 });
})();
"""

# When the page saw the finger or the mouse button lift (Unix ms, the system clock).
RECORD_RELEASE = """
for (const type of ["pointerup", "pointercancel"]) {
  window.addEventListener(type, (e) => {
    window.__releasedAt = performance.timeOrigin + e.timeStamp;
  }, true);
}
"""

# Hide the page (headless Chromium never does it by itself); returns when, in Unix ms.
HIDE = """(() => {
  const at = performance.timeOrigin + performance.now();
  Object.defineProperty(document, "visibilityState", { value: "hidden", configurable: true });
  Object.defineProperty(document, "hidden", { value: true, configurable: true });
  document.dispatchEvent(new Event("visibilitychange"));
  return at;
})()"""
SHOW = """
delete document.visibilityState; delete document.hidden;
document.dispatchEvent(new Event("visibilitychange"));
"""


@contextmanager
def chromium() -> Iterator[Any]:
    if not CHROMIUM.exists():
        if os.environ.get("CI"):
            pytest.fail("chromium is missing: .ci/run installs it (apt-get install chromium)")
        pytest.skip("no /usr/bin/chromium here (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True,
                                    args=["--no-sandbox"])
        try:
            yield browser
        finally:
            browser.close()


@dataclass
class Pad:
    """The centre and radius of an element (the joystick), in CSS pixels of the viewport."""

    x: float
    y: float
    r: float

    def at(self, dx: float, dy: float) -> tuple[float, float]:
        """The point at a deflection (dx right, dy up, unit: the radius)."""
        return self.x + dx * self.r, self.y - dy * self.r


def pad_of(page: Any, label: str) -> Pad:
    box = page.get_by_label(label, exact=True).bounding_box()
    assert box is not None, f"{label} is not visible"
    return Pad(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2, box["width"] / 2)


class Touch:
    """One finger through CDP: down, move in steps, hold, up."""

    def __init__(self, page: Any) -> None:
        self.cdp = page.context.new_cdp_session(page)

    def _send(self, kind: str, points: list[tuple[float, float]]) -> None:
        self.cdp.send("Input.dispatchTouchEvent", {
            "type": kind,
            "touchPoints": [{"x": x, "y": y, "id": 1, "radiusX": 4, "radiusY": 4, "force": 1}
                            for x, y in points],
        })

    def down(self, x: float, y: float) -> None:
        self._send("touchStart", [(x, y)])
        self.pos = (x, y)

    def move(self, x: float, y: float, steps: int = 5) -> None:
        x0, y0 = self.pos
        for i in range(1, steps + 1):
            self._send("touchMove", [(x0 + (x - x0) * i / steps, y0 + (y - y0) * i / steps)])
        self.pos = (x, y)

    def up(self) -> None:
        self._send("touchEnd", [])


class Mouse:
    """The same gestures with Playwright's mouse."""

    def __init__(self, page: Any) -> None:
        self.mouse = page.mouse

    def down(self, x: float, y: float) -> None:
        self.mouse.move(x, y)
        self.mouse.down()

    def move(self, x: float, y: float, steps: int = 5) -> None:
        self.mouse.move(x, y, steps=steps)

    def up(self) -> None:
        self.mouse.up()


def field(page: Any, key: str) -> Any:
    """A value of the status region (robot, link, mode, e-stop, socket...)."""
    return page.get_by_label("status", exact=True).locator(f'[data-k="{key}"]')


def map_point(page: Any, x: float, y: float) -> tuple[float, float]:
    """Viewport pixel of the odom-frame point (x, y) on the map, from the map's own view."""
    canvas = page.get_by_label("map", exact=True)
    box = canvas.bounding_box()
    view = canvas.evaluate("c => [c.dataset.cx, c.dataset.cy, c.dataset.ppm].map(Number)")
    cx, cy, ppm = view
    return (box["x"] + box["width"] / 2 + (x - cx) * ppm,
            box["y"] + box["height"] / 2 - (y - cy) * ppm)
