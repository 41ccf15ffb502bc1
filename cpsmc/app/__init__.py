"""What a user calls: the command line and its preflight (:mod:`.cli`), the run of
one job and its outputs (:mod:`.runner`), everything checked before a run
(:mod:`.prepare`) and the Python API behind :func:`cpsmc.run` (:mod:`.api`).
"""
