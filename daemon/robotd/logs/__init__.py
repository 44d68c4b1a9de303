"""robotd's MCAP logs: the writer (:mod:`.sink`, its thread in :mod:`.writer`), crash salvage
(:mod:`.salvage`), reading a file or a run (:mod:`.reader`) and re-running the controller over a
file (:mod:`.recompute`).

See docs/logs.md for the file layout and the tools built on these modules.
"""

ACTIVE_SUFFIX = ".mcap.active"
"""A file being written; renamed to ``.mcap`` when finished."""
SALVAGE_SUFFIX = ".salvage"
"""Appended to a salvage's output name while it is written (``<stem>.mcap.salvage``), renamed
onto that name once whole: not ``*.mcap``, so never listed, budgeted or read as a log."""
DAMAGED_SUFFIX = ".mcap.damaged"
"""A leftover whose salvage stopped at damage, not at its torn end: kept as it was."""
MAX_CHUNK_BYTES = 64 * 2**20
"""The largest uncompressed chunk the tools expand: robotd writes at most 4 MiB
(``robotd.logs.mcapfile.CHUNK_SIZE_CAP``); a larger declared size is damage, or a
decompression bomb that would be expanded in memory whole."""
MCAP_MAGIC = b"\x89MCAP0\r\n"
"""What an MCAP file starts with, and a finished one ends with."""
METADATA_NAME = "robotd"
"""The metadata record robotd writes at the start of every file."""
STATE_TOPIC = "/control/state"
"""The record every file starts with: the controller's state before the file's first tick."""
