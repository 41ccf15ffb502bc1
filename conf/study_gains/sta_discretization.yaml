# experiment=discretization on the upright model: section 3.1's lam = 0.022,
# W = 0.15 never reach sliding in 6 s there (sigma_ss about 0.7 m/s at every
# Ts), so sampling could not show; these gains slide within the first second
# (sigma_ss about 2e-6 m/s at Ts = 1 ms). Levant's rule lam = 1.5 sqrt(L),
# W = 1.1 L holds them for a perturbation bound L of about 0.45 m/s^2.
lam: 0.5
W: 0.5
