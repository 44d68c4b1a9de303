"""The bridge and the ros2 log profile cost nothing when off: the daemon's modules import
neither rosbags nor robotd.ros2 (a robot without the ros2 extra runs unchanged)."""

from __future__ import annotations

import subprocess
import sys

CHECK = """
import sys
import robotd.frontends, robotd.logs.sink, robotd.main, robotd.service
from robotd import frontends
from robotd.config import Settings
assert frontends.enabled(Settings()) == []
loaded = [m for m in sys.modules if m.split(".")[0] in ("rosbags", "xxhash")
          or m.startswith("robotd.ros2")]
assert not loaded, loaded
"""


def test_daemon_modules_do_not_import_ros2() -> None:
    run = subprocess.run([sys.executable, "-c", CHECK], capture_output=True, text=True,
                         timeout=60)
    assert run.returncode == 0, run.stderr
