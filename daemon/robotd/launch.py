"""The ``robotd`` command and ``python -m robotd``: import the daemon, then run it.

Importing the daemon builds ~100,000 objects (modules, classes, functions, pydantic
validators) that live as long as the process. With the cycle collector on, the import ran ~100
collections over them and freed almost nothing. So ``robotd.main`` and what it brings (robotd's
modules, Zenoh, mcap, pyserial) are imported with the collector paused (6 % fewer instructions
for the whole import, under callgrind), and :func:`gc.freeze` then moves what the import built
out of every later collection.

A few libraries are imported first, with the collector on: their imports discard classes
(ssl's and socket's enum conversions, datetime's pure-Python twins, pydantic's slotted
dataclasses), ~0.3 MB that only the collector frees. Paused, it stayed resident for good.
"""

from __future__ import annotations

import gc


def main() -> int:
    import asyncio  # noqa: F401  (the libraries that leave garbage: see above)
    import datetime  # noqa: F401

    import pydantic.fields
    import pydantic.main
    import pydantic.types  # noqa: F401

    gc.disable()
    try:
        from robotd.main import main as run  # the rest of the daemon, collector paused
    finally:
        gc.freeze()
        gc.enable()
    return run()
