"""``python -m cpsmc.identify``: the identification of the paper's unstated scenarios (:mod:`cpsmc.studies.identify`)."""

import sys

from cpsmc.studies.identify import main

if __name__ == "__main__":
    sys.exit(main())
