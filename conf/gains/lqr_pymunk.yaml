# Not in the paper: a baseline a reviewer asks for, at the rigid-body plant's 100 Hz.
Ts: 0.01
Q: [100.0, 1.0, 10.0, 1.0]
R: 1.0
paper_c: [0.2526, 16.37, 6.45]   # only to log sigma beside the sliding-mode runs
