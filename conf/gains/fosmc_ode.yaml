# Section 3.1 (Matlab/Simulink, Table 1).
h: 1.36
paper_c: [1.0, 3.2, 8.2]
