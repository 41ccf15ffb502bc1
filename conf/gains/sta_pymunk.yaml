# Section 3.2 (rigid-body simulation, Table 2), 100 Hz control.
Ts: 0.01
lam: 0.566
W: 0.1025
u_m: 1.0
paper_c: [0.2526, 16.37, 6.45]
