# Section 3.2 (rigid-body simulation, Table 2), 100 Hz control. The paper
# lists both "mu = 0.025" and "mu0 = 0.027"; mu0 of law (17) is 0.027.
Ts: 0.01
alpha0: 0.522
omega1: 1.70
gamma1: 1.104
alpha_m: 0.752
epsilon: 0.25
mu0: 0.027
u_m: 1.0
paper_c: [0.2526, 16.37, 6.45]
