"""Reports that only read files: a sweep's jobs, the tables that mirror the
paper's Tables 1 and 2 with its claims, the figures and the Hydra callback
(:mod:`.report`). Studies add their writers through the ``cpsmc.studies``
registry; nothing here imports an engine or a study.
"""
