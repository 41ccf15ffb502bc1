"""``python -m cpsmc.recover``: RUN_DIR_OR_MCAP: an unfinalised run.mcap made whole (:mod:`cpsmc.io.recover`)."""

import sys

from cpsmc.io.recover import main

if __name__ == "__main__":
    sys.exit(main())
