"""``python -m cpsmc.animate``: RUN_DIR: an animation of a run (:mod:`cpsmc.tools.animate`)."""

import sys

from cpsmc.tools.animate import main

if __name__ == "__main__":
    sys.exit(main())
