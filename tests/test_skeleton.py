"""The distribution is installed with both console entry points importable."""

import importlib.metadata

import robotd
from robotctl.cli import build_parser


def test_version_matches_distribution() -> None:
    assert importlib.metadata.version("robotd") == robotd.__version__


def test_console_scripts_declared() -> None:
    eps = {ep.name: ep.value for ep in importlib.metadata.entry_points(group="console_scripts")}
    assert eps["robotd"] == "robotd.main:main"
    assert eps["robotctl"] == "robotctl.cli:main"
    assert build_parser().prog == "robotctl"
