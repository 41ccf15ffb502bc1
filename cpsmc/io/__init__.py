"""Files and sockets: the MCAP recorder (:mod:`.recorder`, with its compiled JSON
encoder :mod:`.jsonfast`), fast read-back (:mod:`.mcapread`), recovery of a
killed run's log (:mod:`.recover`), the live Foxglove view (:mod:`.live`) and
layout (:mod:`.layout`), run directories (:mod:`.rundir`) and the results store
(:mod:`.store`). Runs no engine.
"""
