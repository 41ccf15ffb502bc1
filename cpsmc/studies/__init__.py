"""Studies beyond a single run, each registering its sweep writer with the report
(entry-point group ``cpsmc.studies``): sharded Monte Carlo (:mod:`.montecarlo`),
the identification of the paper's unstated scenarios (:mod:`.identify`), the
discretisation study (:mod:`.discretization`) and the describing-function limit
cycle (:mod:`.describing`).
"""
