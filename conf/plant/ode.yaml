# Analytic cart-pole, RK4 at fixed step. model: paper (equation (2) as printed,
# a hanging pendulum) | upright (the physical inverted pendulum).
defaults:
  - ode_schema
  - _self_
backend: ode
model: paper
m: 0.25     # pendulum mass, kg
M: 1.0      # cart mass, kg
l: 0.45     # pendulum length, m
g: 9.8      # m/s^2
b_cart: 0.0   # viscous cart friction, N s/m
b_pivot: 0.0  # viscous pivot friction, N m s/rad
dt: 1.0e-4    # integration step, s (the paper does not state its solver)
