"""The ``robotd`` command and ``python -m robotd``: import the daemon, then run it.

Importing the daemon builds ~100,000 objects (modules, classes, functions, pydantic
validators) that live as long as the process. With the cycle collector on, the import ran ~100
collections over them and freed almost nothing. So ``robotd.main`` and what it brings (robotd's
modules, Zenoh, mcap, pyserial) are imported with the collector paused (6 % fewer instructions
for the whole import, under callgrind), and :func:`gc.freeze` then moves what the import built
out of every later collection.

A few libraries are imported first, with the collector on: their imports discard classes
(socket's enum conversions, datetime's pure-Python twins, pydantic's slotted dataclasses), which
only the collector frees. Paused, they stayed resident for good.

asyncio is imported with ``ssl`` unavailable (``sys.modules["ssl"] = None``), so it goes without
TLS for the whole process, as on a Python built without ssl: its TLS (``start_tls``, the ``ssl=``
of ``create_connection`` and ``create_server``) raises. robotd uses none: Zenoh's TLS is its
own, in Rust, and the web console and the Foxglove server are plain (behind a TLS proxy if need
be). ssl with OpenSSL's libssl cost 1.3 MB of RSS and 8 ms of start-up. The entry is removed
again at once: ``import ssl`` itself still works afterwards.
"""

from __future__ import annotations

import gc
import sys


def import_asyncio_without_tls() -> None:
    """Import asyncio with ``ssl`` unavailable (see above); nothing if asyncio is imported."""
    blocked = "ssl" not in sys.modules
    if blocked:
        sys.modules["ssl"] = None  # type: ignore[assignment]
    try:
        import asyncio  # noqa: F401
    finally:
        if blocked:
            del sys.modules["ssl"]  # `import ssl` itself works again


def main() -> int:
    import_asyncio_without_tls()  # the first of the libraries that leave garbage: see above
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
