"""Run one experiment, or a sweep with -m. See README.md. The same as the
``cpsmc`` command that ``pip install`` puts on the PATH.

    python experiments/run.py                                   # defaults: ASTA, nominal, printed model
    python experiments/run.py controller=asta scenario=uncertainty
    python experiments/run.py -m experiment=table1              # the paper's Table 1
"""

from cpsmc.app.cli import console_main

if __name__ == "__main__":
    console_main()
