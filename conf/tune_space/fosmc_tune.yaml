# Search space of experiment=tune for FOSMC (32): the switching gain h (m/s^2).
controller.h: interval(0.05, 10.0)
