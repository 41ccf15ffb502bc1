# Search space of experiment=tune for the LQR baseline: the input weight R.
controller.R: tag(log, interval(0.001, 100.0))
