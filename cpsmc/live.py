"""``python -m cpsmc.live``: a headless viewer of a live run (:mod:`cpsmc.io.live`)."""

import sys

from cpsmc.io.live import main

if __name__ == "__main__":
    sys.exit(main())
