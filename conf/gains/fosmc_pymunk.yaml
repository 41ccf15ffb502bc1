# Section 3.2 (rigid-body simulation, Table 2), 100 Hz control.
Ts: 0.01
h: 2.325
paper_c: [0.2526, 16.37, 6.45]
