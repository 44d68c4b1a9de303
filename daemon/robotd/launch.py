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

asyncio is imported with ``ssl`` unavailable (``sys.modules["ssl"] = None``), so it goes without
TLS, as on a Python built without ssl: robotd serves nothing over TLS from Python (Zenoh's TLS is
its own, in Rust; the web console and the Foxglove server are plain on the robot's network),
and ssl with OpenSSL's libssl cost 1.3 MB of RSS and 8 ms of start-up. The entry is removed
again at once, so a bridge that imports ssl gets it as usual.
"""

from __future__ import annotations

import gc
import sys


def main() -> int:
    blocked = sys.modules.setdefault("ssl", None) is None  # asyncio without TLS: see above
    try:
        import asyncio  # noqa: F401  (the libraries that leave garbage: see above)
    finally:
        if blocked:
            del sys.modules["ssl"]  # a bridge that wants ssl imports it as usual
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
