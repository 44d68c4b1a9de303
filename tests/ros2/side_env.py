"""The emulated ROS 2 side's own venv: eclipse-zenoh 1.6.2 (the version rmw_zenoh vendors),
rosbags and xxhash, apart from robotd's (zenoh 1.10).

Created once and reused: ``$ROBOTD_ROS_SIDE`` or ``~/.cache/robotd/ros-side``; a stamp file
holds the requirements it was built with, a lock file serialises concurrent creators.
``.ci/run`` calls ``python3 tests/ros2/side_env.py`` before the tests; the tests call
:func:`ensure` (a no-op when the venv is there).
"""

from __future__ import annotations

import fcntl
import os
import subprocess
import sys
from pathlib import Path

REQUIREMENTS = ("eclipse-zenoh==1.6.2", "rosbags>=0.10.4", "xxhash>=3")


def location() -> Path:
    default = Path.home() / ".cache" / "robotd" / "ros-side"
    return Path(os.environ.get("ROBOTD_ROS_SIDE", default))


def ensure() -> Path:
    """The side venv's python, created if missing or built from other requirements."""
    root = location()
    python = root / "bin" / "python"
    stamp = root / ".requirements"
    wanted = "\n".join(REQUIREMENTS)
    root.parent.mkdir(parents=True, exist_ok=True)
    with open(root.parent / f".{root.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if python.exists() and stamp.exists() and stamp.read_text() == wanted:
            return python
        subprocess.run([sys.executable, "-m", "venv", "--clear", str(root)], check=True)
        subprocess.run([str(python), "-m", "pip", "install", "-q", *REQUIREMENTS], check=True)
        stamp.write_text(wanted)
    return python


if __name__ == "__main__":
    print(ensure())
