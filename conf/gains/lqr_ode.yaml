# Not in the paper: a baseline a reviewer asks for. Q on (theta, dtheta, y, dy).
Q: [100.0, 1.0, 10.0, 1.0]
R: 1.0
paper_c: [1.0, 3.2, 8.2]   # only to log sigma beside the sliding-mode runs
