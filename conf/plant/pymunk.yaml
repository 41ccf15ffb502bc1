# Rigid-body cart (pymunk): chassis, two driven axles with DC motors, wheel
# friction on the ground, pendulum on a pivot. Always an upright pendulum.
# Parameters default to the paper's (m, M including the wheels, l); the
# linearised dynamics match plant=ode plant.model=upright (see cpsmc/plants/rigid.py).
defaults:
  - pymunk_schema
  - _self_
backend: pymunk
model: upright
m: 0.25     # pendulum mass, kg
M: 1.0      # cart mass including both axles, kg
l: 0.45     # pivot to the pendulum's centre of mass, m
g: 9.8      # m/s^2
b_cart: 0.0   # viscous drag on the chassis, N s/m
b_pivot: 0.0  # viscous pivot friction, N m s/rad
dt: 1.0e-3    # physics step, s
J: 1.0e-5     # pendulum inertia about its centre of mass, kg m^2 (a 1 cm bob; point mass = 0)
rod_length: ${plant.l}   # pivot to tip, m (ground contact, drawing)
wheel_mass: 0.1          # per axle (pair of wheels), kg, part of M
wheel_inertia: 8.0e-5    # per axle, kg m^2
wheel_radius: 0.04       # m
wheelbase: 0.5           # m (long and low: the paper's gains ask for ~3 g at t = 0)
chassis_height: 0.04     # m
ground_friction: 3.0     # Coulomb coefficient wheel/ground, grippy like ODE contacts; 1.0 = rubber on
                         # concrete (the section 3.2 gains then slip and limit-cycle); 0: wheels slide
iterations: 20           # pymunk solver iterations
lift_tolerance: 0.005    # a wheel this far above the ground has left it, m
drivetrain: motors       # motors | ideal (force straight on the chassis, for validation)
motor:
  R: 2.0       # armature resistance, ohm
  K_t: 0.02    # torque constant, N m / A
  K_e: 0.02    # back-EMF constant, V s / rad
  gear: 5.0    # motor turns per wheel turn
  V_max: 12.0  # supply voltage limit, V
  b_m: 0.0     # viscous shaft friction, N m s / rad
  tau_c: 0.0   # Coulomb shaft friction, N m
