# Search space of experiment=tune for STA (33): lambda and W.
controller.lam: interval(0.01, 5.0)
controller.W: interval(0.01, 5.0)
