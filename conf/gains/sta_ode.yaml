# Section 3.1 (Matlab/Simulink, Table 1).
lam: 0.022
W: 0.15
u_m: 1.0
paper_c: [1.0, 3.2, 8.2]
