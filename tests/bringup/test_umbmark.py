"""The UMBmark formulas, pinned by a case worked by hand, and their first-order model checked
against the simulated plant driving a square."""

from __future__ import annotations

import math

import pytest

from robotd.core.umbmark import (
    ImplausibleError,
    ReturnErrors,
    corrected_geometry,
    correction,
    in_frame,
    square,
    to_world,
)


def test_hand_worked_case() -> None:
    # alpha = 0.02 rad too much per turn, beta = 0.03 rad of curve per 1 m leg, b = 0.16 m.
    # By the model: e_ccw = 2 * 1 * (0.02 + 0.03) * (1, -1) = (0.1, -0.1),
    #               e_cw = -2 * 1 * (0.03 - 0.02) * (1, 1) = (-0.02, -0.02).
    e = ReturnErrors(x_cw=-0.02, y_cw=-0.02, x_ccw=0.1, y_ccw=-0.1)
    c = correction(e, side=1.0, track=0.16, scale=1.01)
    # alpha = ((-0.02 + 0.1) + (-0.02 + 0.1)) / 8 = 0.02; beta = ((0.1 + 0.02) + 0.12) / 8 = 0.03
    assert c.alpha == pytest.approx(0.02, abs=1e-15)
    assert c.beta == pytest.approx(0.03, abs=1e-15)
    # R = 0.5 / sin(0.015) = 33.33458 m; E_d = (R + 0.08) / (R - 0.08) = 1.0048114
    assert c.diameter_ratio == pytest.approx(1.0048114, abs=1e-7)
    # c_L = 2 / (E_d + 1) = 0.9976001, c_R = 2 / (1 / E_d + 1) = 1.0023999
    assert c.factor_left == pytest.approx(0.9976001, abs=1e-7)
    assert c.factor_right == pytest.approx(1.0023999, abs=1e-7)
    # E_b = (pi / 2) / (pi / 2 + 0.02) = 0.9874277
    assert c.track_factor == pytest.approx(0.9874277, abs=1e-7)
    g = corrected_geometry(c, radius=0.033, track=0.16, factor_left=1.0, factor_right=1.0)
    assert g["radius"] == pytest.approx(0.03333)  # 0.033 * 1.01
    assert g["track"] == pytest.approx(0.16 * 0.9874277 * 1.01)  # E_b * s * b
    assert g["radius_factor_left"] == pytest.approx(0.9976001)
    assert e.e_max == pytest.approx(math.hypot(0.1, 0.1))


def _drive(side: float, clockwise: bool, alpha: float, beta: float) -> tuple[float, float]:
    """Where a robot with these systematic errors really ends: legs curving by beta, turns
    of 90 deg + alpha (exact arcs, no small-angle approximation)."""
    x = y = th = 0.0
    for _ in range(4):
        if beta == 0.0:
            x, y = x + side * math.cos(th), y + side * math.sin(th)
        else:
            r = side / beta
            x, y = x + r * (math.sin(th + beta) - math.sin(th)), y - r * (
                math.cos(th + beta) - math.cos(th))
        th += beta + (-1 if clockwise else 1) * (math.pi / 2 + alpha)
    return x, y


@pytest.mark.parametrize(("alpha", "beta"), [(0.02, 0.03), (-0.04, 0.01), (0.0, -0.05)])
def test_first_order_model_recovers_alpha_beta(alpha: float, beta: float) -> None:
    x_cw, y_cw = _drive(1.0, True, alpha, beta)
    x_ccw, y_ccw = _drive(1.0, False, alpha, beta)
    c = correction(ReturnErrors(x_cw, y_cw, x_ccw, y_ccw), 1.0, 0.16)
    # first order: the error left is of the order of alpha * beta, beta^2
    assert c.alpha == pytest.approx(alpha, abs=3e-3)
    assert c.beta == pytest.approx(beta, abs=3e-3)


def test_square_and_frames() -> None:
    assert square(1.0, clockwise=False)[1] == (1.0, 1.0, math.pi)
    assert square(2.0, clockwise=True)[0] == (2.0, 0.0, -math.pi / 2)
    origin = (1.0, 2.0, 0.7)
    back = in_frame(origin, (*to_world(origin, 0.3, -0.4), 0.0))
    assert back == pytest.approx((0.3, -0.4))


@pytest.mark.parametrize(
    ("errors", "kw", "message"),
    [
        (ReturnErrors(0.0, 0.0, 1.5, 0.0), {}, "larger than the square's side"),
        (ReturnErrors(-0.4, -0.4, 0.4, -0.4), {"track": 0.5}, "wheel diameter ratio"),
        (ReturnErrors(0.9, 0.9, 0.9, -0.9), {}, "track factor"),
        (ReturnErrors(0.0, 0.0, 0.0, 0.0), {"scale": 1.5}, "went 1.5000x the distance"),
        (ReturnErrors(0.0, 0.0, 0.0, 0.0), {"side": -1.0}, "side must be a positive"),
    ],
)
def test_implausible_measurements_refused(errors: ReturnErrors, kw: dict, message: str) -> None:
    args = {"side": 1.0, "track": 0.16, **kw}
    with pytest.raises(ImplausibleError, match=message):
        correction(errors, **args)


def test_not_numbers_refused() -> None:
    with pytest.raises(ImplausibleError, match="x_cw must be a finite number"):
        ReturnErrors(math.nan, 0.0, 0.0, 0.0)
    with pytest.raises(ImplausibleError, match="y_ccw must be a finite number"):
        ReturnErrors(0.0, 0.0, 0.0, "0.1")  # type: ignore[arg-type]


def test_measured_by_hand_each_run_starts_back_on_the_mark(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """Each stop is measured from the start mark, but each run had started where the last one
    stopped: the errors of the runs added up (the third 0.69 m off the mark)."""
    import argparse

    from robotctl import cmd_calibrate

    class StillWatch:
        def settled(self, timeout: float) -> None: ...
        def pose(self) -> tuple[float, float, float]: return (0.0, 0.0, 0.0)
        def record(self) -> None: ...
        def recorded(self) -> dict[str, list[dict[str, float]]]: return {}

    answers = iter(["0.01 0.02", "", "0.03 0.04"])
    monkeypatch.setattr("builtins.input", lambda: next(answers))
    driver = cmd_calibrate.Driver(None, argparse.Namespace(truth=False), StillWatch())
    monkeypatch.setattr(driver, "goal", lambda *a: None)
    first = driver.run("cw 1", [(1.0, 0.0, None)])
    assert "back on the start mark" not in capsys.readouterr().err
    second = driver.run("cw 2", [(1.0, 0.0, None)])
    err = capsys.readouterr().err
    assert err.index("put the robot back on the start mark") < err.index("where did the robot")
    assert (first.actual, second.actual) == ((0.01, 0.02), (0.03, 0.04))
    for end in (EOFError, KeyboardInterrupt):  # Ctrl-C had ended robotctl without a word
        monkeypatch.setattr("builtins.input", lambda e=end: (_ for _ in ()).throw(e))
        with pytest.raises(cmd_calibrate.CommandFailed, match="not put back on the mark"):
            driver.run("cw 3", [(1.0, 0.0, None)])
    driver.measured_by_hand = 0  # the first run: no mark to go back to, a stop to measure
    monkeypatch.setattr("builtins.input", lambda: (_ for _ in ()).throw(KeyboardInterrupt))
    with pytest.raises(cmd_calibrate.CommandFailed, match="no measurement given"):
        driver.run("cw 1", [(1.0, 0.0, None)])
