"""The ``robotd`` command and ``python -m robotd``: import the daemon, then run it.

Importing the daemon builds ~100,000 objects (modules, classes, functions, pydantic
validators) that live as long as the process. With the cycle collector on, the import ran ~100
collections over them (~30 ms of a ~0.3 s start here) and freed nothing. So the import runs with
the collector paused, and :func:`gc.freeze` then moves what it built out of every later
collection: a full collection no longer walks the whole program at run time either.
"""

from __future__ import annotations

import gc


def main() -> int:
    gc.disable()
    try:
        from robotd.main import main as run  # the whole daemon: imported here, collector paused
    finally:
        gc.freeze()
        gc.enable()
    return run()
