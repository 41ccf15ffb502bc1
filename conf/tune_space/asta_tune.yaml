# Search space of experiment=tune for ASTA (15)-(17).
controller.alpha0: interval(0.05, 5.0)
controller.omega1: interval(0.1, 5.0)
controller.gamma1: interval(0.1, 5.0)
controller.epsilon: interval(0.05, 3.0)
controller.alpha_m: interval(0.01, 1.0)
