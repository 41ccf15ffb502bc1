"""``python -m cpsmc.layout``: the Foxglove layout of a run's channels (:mod:`cpsmc.io.layout`)."""

import sys

from cpsmc.io.layout import main

if __name__ == "__main__":
    sys.exit(main())
