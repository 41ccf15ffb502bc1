# Section 3.1 (Matlab/Simulink, Table 1). The paper gives no alpha0 here;
# 0.522 is the only alpha0 it states (section 3.2). It writes "mu = 0.15",
# taken as mu0 of law (17).
omega1: 1.5
gamma1: 2.25
epsilon: 1.3
mu0: 0.15
alpha_m: 0.25
u_m: 1.0
alpha0: 0.522
paper_c: [1.0, 3.2, 8.2]
