"""``python -m robotd``: the daemon (same as the ``robotd`` console script)."""

import sys

from robotd.launch import main

sys.exit(main())
