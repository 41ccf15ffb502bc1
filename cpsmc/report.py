"""``python -m cpsmc.report``: SWEEP_DIR: a sweep's tables, claims and figures (:mod:`cpsmc.analysis.report`)."""

import sys

from cpsmc.analysis.report import main

if __name__ == "__main__":
    sys.exit(main())
