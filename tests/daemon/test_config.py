"""Settings: defaults < TOML file < flags; every bad input is exit 2 naming file and field."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from robotd.config import (
    ConfigError,
    Settings,
    as_plain,
    field_paths,
    load_settings,
    to_toml,
    unknown_keys,
    validate,
)
from robotd.config_change import merge_controller_change
from robotd.core.params import MAX_PWM
from robotd.main import build_parser, main
from robotd.messages import PayloadError
from robotd.protocol import messages as wire

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "deploy" / "robotd.toml"


def _settings(argv: list[str]) -> Settings:
    from robotd.config import settings_from_args

    return settings_from_args(build_parser().parse_args(argv))


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "robotd.toml"
    p.write_text(text)
    return p


def test_defaults() -> None:
    s = load_settings()
    assert s.name == "bot"
    assert s.zenoh.mode == "peer"
    assert s.zenoh.listen == ("tcp/127.0.0.1:7447",)
    assert s.zenoh.multicast_scouting is False
    assert s.controller.period == 0.1
    assert s.controller.cmd_timeout == 0.5
    assert s.serial.port == "/dev/ttyACM0"


def test_file_overrides_defaults_and_flags_override_file(tmp_path: Path) -> None:
    cfg = _write(tmp_path, """
name = "rover"
[controller]
period = 0.05
[controller.pid_left]
kp = 9
[serial]
port = "/dev/ttyUSB0"
""")
    s = _settings(["--config", str(cfg)])
    assert (s.name, s.controller.period, s.serial.port) == ("rover", 0.05, "/dev/ttyUSB0")
    assert s.controller.pid_left.kp == 9.0 and s.controller.pid_right.kp == 6.0
    zenoh_file = tmp_path / "z.json5"  # checked at validation: it must exist and parse
    zenoh_file.write_text("{}")
    s = _settings(["--config", str(cfg), "--name", "r2", "--period", "0.02", "--port", "/dev/x",
                   "--listen", "tcp/127.0.0.1:9000", "--listen", "tcp/127.0.0.1:9001",
                   "--connect", "tcp/127.0.0.1:7000", "--log-dir", "/tmp/l", "--sim",
                   "--zenoh-config", str(zenoh_file)])
    assert (s.name, s.controller.period, s.serial.port) == ("r2", 0.02, "/dev/x")
    assert s.zenoh.listen == ("tcp/127.0.0.1:9000", "tcp/127.0.0.1:9001")
    assert s.zenoh.connect == ("tcp/127.0.0.1:7000",)
    assert s.zenoh.config_file == str(zenoh_file)
    assert (s.log.dir, s.sim) == ("/tmp/l", True)
    assert s.controller.pid_left.kp == 9.0  # untouched by flags


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ('name = "bot"\nbogus = 1\n', r"bogus: unknown key"),
        ("[controller.geometry]\nradius = -0.03\n",
         r"controller\.geometry\.radius: Input should be greater than 0 \(got -0\.03\)"),
        ("[controller.geometry]\nradius = nan\n",
         r"controller\.geometry\.radius: must be a finite number, got nan"),
        ("[controller.pid_left]\nkp = inf\n", r"controller\.pid_left\.kp: must be a finite"),
        ('[controller]\nperiod = "fast"\n', r"controller\.period: Input should be a valid number"),
        ('[serial]\nbaud = "115200"\n', r"serial\.baud: Input should be a valid integer"),
        ("[serial]\nbaud = 115200.5\n", r"serial\.baud: Input should be a valid integer"),
        ("[controller.limits.linear]\nmax_velocty = 1.0\n",
         r"controller\.limits\.linear\.max_velocty"),
        ('[controller.pid_left]\nanti_windup = "sometimes"\n',
         r"controller\.pid_left\.anti_windup"),
        ('[zenoh]\nlisten = ["127.0.0.1"]\n', r"zenoh\.listen\.0: .*not a Zenoh endpoint"),
        ('[zenoh]\nmode = "server"\n', r"zenoh\.mode"),
        ("when = 1979-05-27T07:32:00Z\n", r"when: unsupported value type datetime"),
        ("name = \"has space\"\n", r"name: String should match pattern"),
    ],
)
def test_bad_file_names_file_and_field(tmp_path: Path, text: str, expected: str) -> None:
    cfg = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_settings(cfg)
    message = str(info.value)
    assert message.startswith(str(cfg)), message
    assert re.search(expected, message), message


def test_toml_syntax_error_has_the_line(tmp_path: Path) -> None:
    cfg = _write(tmp_path, 'name = "bot"\n[controller\nperiod = 0.1\n')
    with pytest.raises(ConfigError, match=r"TOML syntax error: .*line 2"):
        load_settings(cfg)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"nope\.toml: config file not found"):
        load_settings(tmp_path / "nope.toml")


def test_bad_flag_is_named() -> None:
    with pytest.raises(
        ConfigError, match=r"controller\.period: .*than or equal to 0.001.*\(from --period\)"
    ):
        _settings(["--period", "-1"])
    with pytest.raises(ConfigError, match=r"controller\.period: must be a finite number"):
        _settings(["--period", "nan"])


def test_main_exits_2_on_bad_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = _write(tmp_path, "[controller.geometry]\nradius = -1\n")
    assert main(["--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert "robotd: config error:" in err and "controller.geometry.radius" in err
    assert main(["--config", str(tmp_path / "missing.toml")]) == 2
    assert main(["--period", "inf"]) == 2


def test_print_config_round_trips(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--print-config", "--name", "printed"]) == 0
    text = capsys.readouterr().out
    again = validate(tomllib.loads(text), "printed", {})
    assert again.name == "printed"
    assert again == load_settings(flags={("name",): "printed"})
    assert main(["--print-config", "json"]) == 0
    assert json.loads(capsys.readouterr().out)["zenoh"]["listen"] == ["tcp/127.0.0.1:7447"]


def test_a_printed_config_with_a_token_says_the_mask_is_no_token(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = _write(tmp_path, '[web]\nenabled = true\ntoken = "abcdefghijklmnopqrstu"\n')
    assert main(["--config", str(cfg), "--print-config"]) == 0
    (tmp_path / "printed").mkdir()
    printed = _write(tmp_path / "printed", capsys.readouterr().out)
    assert 'token = "**********"' in printed.read_text()  # the token itself never shown
    with pytest.raises(ConfigError) as info:
        load_settings(printed)
    message = str(info.value)
    assert "web.token: this is the mask a dump of the settings shows" in message, message
    assert "put the real one here" in message, message
    # a real token that merely contains asterisks is still a token
    assert load_settings(_write(tmp_path, '[web]\ntoken = "***********x*****"\n')).web.token


def test_to_toml_round_trip_of_defaults() -> None:
    s = Settings()
    assert validate(tomllib.loads(to_toml(s)), "x", {}) == s


def test_example_file_is_the_defaults_and_mentions_every_key() -> None:
    example = load_settings(EXAMPLE)
    # but the port: the name the installed udev rule gives the board (install.sh's next step
    # is `systemctl enable --now robotd`, with no --port)
    assert example.serial.port == "/dev/robot-base"
    assert example.model_copy(update={"serial": Settings().serial}) == Settings()
    # Uncommenting the optional keys gives a TOML file naming every field in its table and
    # nothing else (some optional keys are alternatives, so it need not validate as a whole).
    text = re.sub(r"^# (\w+ = )", r"\1", EXAMPLE.read_text(), flags=re.MULTILINE)
    data = tomllib.loads(text)
    assert unknown_keys(data, as_plain(Settings())) == []

    def present(path: str) -> bool:
        node = data
        for part in path.split("."):
            if not isinstance(node, dict) or part not in node:
                return False
            node = node[part]
        return True

    missing = [p for p in field_paths() if not present(p)]
    assert not missing, f"deploy/robotd.toml lacks: {missing}"


def test_console_script_exit_code_2(tmp_path: Path) -> None:
    cfg = _write(tmp_path, "[controller]\nperiod = 0\n")
    proc = subprocess.run([sys.executable, "-m", "robotd", "--config", str(cfg)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert f"{cfg}: controller.period: Input should be greater than or equal to 0.001" \
        in proc.stderr


@pytest.mark.parametrize(
    ("flags", "field"),
    [
        (["--period", "0.0001"], "controller.period"),
        (["--period", "1e-9"], "controller.period"),
    ],
)
def test_unphysical_flags_are_refused(flags: list[str], field: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(field)):
        _settings(flags)


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("[controller]\ncmd_timeout = 1e308\n", "controller.cmd_timeout"),
        ("[controller]\ncmd_timeout = 6.0\n", "controller.cmd_timeout"),
        ("[controller]\nperiod = 1e-9\n", "controller.period"),
        ("[controller.pid_left]\nkp = 1e308\n", "controller.pid_left.kp"),
        ("[controller.geometry]\nradius = 1e9\n", "controller.geometry.radius"),
        ("[controller.limits.linear]\nmax_velocity = 1e308\n", "controller.limits"),
        # the log's: 1e-9 s fsynced 133,703 times in 13 s, 1e9 s lost a crash's 15 minutes
        ("[log]\nflush_seconds = 1e-9\n", "log.flush_seconds"),
        ("[log]\nflush_seconds = 1e9\n", "log.flush_seconds"),
        ("[log]\nrotate_seconds = 1e12\n", "log.rotate_seconds"),
        ("[log]\nrotate_bytes = 1\n", "log.rotate_bytes"),
        ("[log]\nqueue_size = 1000000000000\n", "log.queue_size"),
        ("[log]\nmax_total_bytes = 1\n", "log.max_total_bytes"),
        ("[log]\nretry_seconds = 1e-9\n", "log.retry_seconds"),
    ],
)
def test_unphysical_files_are_refused_with_the_field(tmp_path: Path, text: str,
                                                      field: str) -> None:
    path = tmp_path / "robotd.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=re.escape(field)):
        load_settings(path)


def _serial_cases() -> list[tuple[str, int, bool]]:
    """(field, value, accepted by the protocol) at and just past each end of its range."""
    cases = []
    for field, (lo, hi) in (("telemetry_period_ms", wire.TELEMETRY_PERIOD_MS_RANGE),
                            ("watchdog_ms", wire.WATCHDOG_MS_RANGE)):
        cases += [(field, lo - 1, False), (field, lo, True), (field, hi, True),
                  (field, hi + 1, False)]
    return cases


@pytest.mark.parametrize(("field", "value", "ok"), _serial_cases())
def test_serial_ranges_are_the_protocols(tmp_path: Path, field: str, value: int, ok: bool,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    """The config accepts exactly what the firmware accepts in a Configure (no BAD_VALUE)."""
    settings = {"telemetry_period_ms": wire.DEFAULT_TELEMETRY_PERIOD_MS,
                "watchdog_ms": wire.DEFAULT_WATCHDOG_MS, field: value}
    assert (wire.configure_problem(wire.Configure(**settings)) is None) is ok
    # a fast loop and a long telemetry timeout, so that both ends fit the periods (below)
    cfg = _write(tmp_path, f"[controller]\nperiod = 0.02\ntelemetry_timeout = 2.0\n"
                           f"[serial]\n{field} = {value}\n")
    if ok:
        assert getattr(load_settings(cfg).serial, field) == value
        return
    assert main(["--config", str(cfg)]) == 2
    assert f"{cfg}: serial.{field}: Input should be" in capsys.readouterr().err


def test_serial_defaults_are_the_firmwares() -> None:
    assert Settings().serial.telemetry_period_ms == wire.DEFAULT_TELEMETRY_PERIOD_MS
    assert Settings().serial.watchdog_ms == wire.DEFAULT_WATCHDOG_MS


@pytest.mark.parametrize(("text", "flags", "expected"), [
    ("", ["--period", "0.2"], r"serial\.watchdog_ms \(300 ms\) must be at least two control "
     r"periods \(400 ms at controller\.period = 0\.2 s\).*\(from --period\)"),
    ("[serial]\nwatchdog_ms = 60\n", [], r"serial\.watchdog_ms \(60 ms\) must be at least two"),
    ("[serial]\ntelemetry_period_ms = 400\n", [],
     r"controller\.telemetry_timeout \(0\.3 s\) must be at least two telemetry intervals "
     r"\(0\.8 s"),
    ("[controller]\nperiod = 0.2\n[serial]\nwatchdog_ms = 400\n", [],
     r"controller\.telemetry_timeout \(0\.3 s\).*\(0\.4 s"),
])
def test_timeouts_must_span_two_periods(tmp_path: Path, text: str, flags: list[str],
                                        expected: str,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    """A watchdog shorter than two control periods stopped the motors between commands (0.8 s
    of 2 s at PWM 0 with the firmware judged "applying"); a telemetry timeout shorter than two
    telemetry intervals dropped the link between samples and lost the travel between them."""
    cfg = _write(tmp_path, text)
    assert main(["--config", str(cfg), *flags]) == 2
    err = capsys.readouterr().err
    assert re.search(expected, err), err
    assert "Value error" not in err and "(top level)" not in err


def test_timeouts_at_two_periods_are_accepted(tmp_path: Path) -> None:
    cfg = _write(tmp_path, "[controller]\nperiod = 0.2\ntelemetry_timeout = 0.4\n"
                           "[serial]\nwatchdog_ms = 400\n")
    s = load_settings(cfg)
    assert (s.controller.period, s.serial.watchdog_ms) == (0.2, 400)


@pytest.mark.parametrize(("text", "flags"), [
    ("", ["--sim", "--ros2"]),  # both defaults: tcp/127.0.0.1:7447
    ("[ros2]\nenabled = true\n", []),
    ("", ["--listen", "tcp/0.0.0.0:7500", "--ros2", "tcp/localhost:7500"]),
    ("[zenoh]\nlisten = [\"tcp/[::1]:7447\"]\n", ["--ros2", "tcp/[::1]:7447"]),
    ("[zenoh]\nlisten = [\"tcp/[::]:7447\"]\n", ["--ros2", "tcp/127.0.0.1:7447"]),
])
def test_a_ros2_router_that_is_robotds_own_bus_is_refused(
        tmp_path: Path, text: str, flags: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    """The bridge had connected to robotd's own session, declared its graph there and said
    "node /robotd ... through tcp/127.0.0.1:7447" where no ROS node would ever see it."""
    cfg = _write(tmp_path, text)
    assert main(["--config", str(cfg), *flags]) == 2
    err = capsys.readouterr().err
    assert "is robotd's own bus" in err and "rmw_zenohd endpoint" in err, err


@pytest.mark.parametrize("flags", [
    ["--ros2", "tcp/10.0.0.5:7447"],
    ["--listen", "tcp/127.0.0.1:7448", "--ros2"],
    ["--listen", "tcp/127.0.0.1:7447", "--ros2", "udp/127.0.0.1:7447"],
    ["--listen", "tcp/0.0.0.0:7447", "--ros2", "tcp/[::1]:7447"],  # another family's socket
])
def test_a_ros2_router_elsewhere_is_accepted(tmp_path: Path, flags: list[str]) -> None:
    assert _settings(["--config", str(_write(tmp_path, "")), *flags]).ros2.enabled


def test_a_section_given_in_part_keeps_the_defaults_of_the_keys_it_leaves_out(
        tmp_path: Path) -> None:
    """A file that set one key of a PID or a limits section had the rest from the bare class:
    ki and the feedforward 0, no acceleration limit, and no angular limit at all."""
    default = Settings().controller
    cfg = _write(tmp_path, "[controller.pid_left]\nkp = 8.0\n"
                           "[controller.limits.linear]\nmax_velocity = 0.3\n")
    c = load_settings(cfg).controller
    assert c.pid_left == default.pid_left.model_copy(update={"kp": 8.0})
    assert c.pid_right == default.pid_right
    assert c.limits.angular == default.limits.angular
    linear = c.limits.linear.resolved
    assert (linear.min_velocity, linear.max_velocity) == (-0.3, 0.3)  # the min mirrors it
    assert linear.max_acceleration == default.limits.linear.max_acceleration == 1.0
    # an empty section is the defaults, too
    assert load_settings(_write(tmp_path, "[controller.limits]\n")).controller == default


@pytest.mark.parametrize("limits", [
    "max_velocity = 0.5\nmax_acceleration = 1.0\nmin_acceleration = -2.0\n",  # the older API
    "max_velocity = 0.5\nmin_velocity = -0.2\nmax_jerk = 5.0\n",
    "max_velocity = 0.5\nmax_acceleration = 1.0\nmax_deceleration = -3.0\n",
])
def test_a_printed_config_reads_back_whatever_limits_it_has(
        tmp_path: Path, limits: str, capsys: pytest.CaptureFixture[str]) -> None:
    """With min_acceleration, the dump carried the limits it fills in beside it, which the
    limiter refuses: robotd refused its own --print-config, and every live change."""
    cfg = _write(tmp_path, f"[controller.limits.linear]\n{limits}")
    assert main(["--config", str(cfg), "--print-config"]) == 0
    (tmp_path / "printed").mkdir()
    printed = _write(tmp_path / "printed", capsys.readouterr().out)
    assert load_settings(printed) == load_settings(cfg)
    live = load_settings(cfg).controller
    changed = merge_controller_change(live, {"pid_left": {"kp": 7.0}})
    assert changed.pid_left.kp == 7.0 and changed.limits == live.limits


def test_a_live_max_velocity_mirrors_an_unset_min_as_in_a_file() -> None:
    """The docs' own live example kept the old mirrored -0.5: the robot still reversed at
    0.5 m/s after max_velocity 0.3."""
    live = Settings().controller
    changed = merge_controller_change(live, {"limits": {"linear": {"max_velocity": 0.3}}})
    assert changed.limits.linear.limit(-1.0, -0.3, -0.3, 0.1) == -0.3
    assert changed.limits.linear.resolved.min_velocity == -0.3
    faster = merge_controller_change(live, {"limits": {"linear": {"max_acceleration": 2.0}}})
    assert faster.limits.linear.resolved.max_deceleration == -2.0


def test_pwm_max_is_the_firmwares_clamp_at_most(tmp_path: Path) -> None:
    """1000 was accepted: the PID wound up behind the firmware's clamp at 255."""
    assert MAX_PWM == wire.PWM_LIMIT
    assert load_settings(_write(tmp_path, "[controller]\npwm_max = 255\n")).controller.pwm_max \
        == 255
    with pytest.raises(ConfigError, match=re.escape("controller.pwm_max: Input should be less "
                                                    "than or equal to 255")):
        load_settings(_write(tmp_path, "[controller]\npwm_max = 256\n"))


@pytest.mark.parametrize(("text", "expected"), [
    ("[controller.goal.polar]\nk_rho = 1e307\n", "k_rho must be <= 100"),
    ("[controller.goal.polar]\nk_beta = -1000.0\n", "k_beta must be >= -100"),
    ("[controller.goal.polar]\nmax_linear = 1e300\n", "max_linear must be <= 10"),
    ("[controller.goal.polar]\nposition_tolerance = 5.0\n", "position_tolerance must be <= 1"),
    ("[status]\nperiod = 1e-6\n", "status.period: Input should be greater than or equal to 0.1"),
    ("[controller.goal.polar]\nheading_tolerance = 0.001\n",
     "heading_tolerance (0.001 rad) is finer than one encoder count turns the robot (0.00346"),
    ("[controller.goal.course]\nk_v = 2.0\n", "k_v must be < min(k_w*pi/2, max_angular)"),
    ("[controller.pid_left]\noutput_min = 300.0\n",
     "controller: pid_left.output_min (300) must be < pwm_max (255)"),
])
def test_settings_without_a_bound_before_have_one(tmp_path: Path, text: str,
                                                  expected: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_settings(_write(tmp_path, text))
    assert expected in str(info.value) and "Value error" not in str(info.value), info.value


def test_refusals_of_a_live_change_name_the_field_and_cut_a_long_key() -> None:
    live = Settings().controller
    with pytest.raises(PayloadError) as info:
        merge_controller_change(live, {"pid_left": {"output_min": -300, "output_max": -256}})
    assert str(info.value) == "controller: pid_left.output_max (-256) must be > -pwm_max (-255)"
    with pytest.raises(PayloadError) as info:
        merge_controller_change(live, {"pid_left": {"k" * 5000: 1}})
    assert len(str(info.value)) < 200 and "unknown key" in str(info.value)


def test_a_printed_config_with_any_unicode_reads_back(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A character beyond U+FFFF was written as JSON's surrogate escapes, which TOML refuses."""
    logs = tmp_path / "logs \U0001F600 \x7f"
    assert main(["--log-dir", str(logs), "--print-config"]) == 0
    printed = _write(tmp_path, capsys.readouterr().out)
    assert load_settings(printed).log.dir == str(logs)
