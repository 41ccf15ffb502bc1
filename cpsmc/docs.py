"""``python -m cpsmc.docs``: the generated blocks of the docs, written or checked (:mod:`cpsmc.tools.docs`)."""

import sys

from cpsmc.tools.docs import main

if __name__ == "__main__":
    sys.exit(main())
