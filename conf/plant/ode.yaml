# Analytic cart-pole, RK4 at a fixed step. Every key and its default is in the
# schema (cpsmc/plants/ode.py PlantConfig, from cpsmc.core.model.CartPoleParams):
# m, M (kg), l (m), g (m/s^2), b_cart, b_pivot, dt (s), model: paper (equation
# (2) as printed, a hanging pendulum) | upright (the physical inverted pendulum).
defaults:
  - ode_schema
  - _self_
