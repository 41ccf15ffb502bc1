# Rigid-body cart (pymunk): chassis, two driven axles with DC motors, wheel
# friction on the ground, pendulum on a pivot. Always an upright pendulum.
# Every key and its default is in the schema (cpsmc/plants/rigid.py
# PymunkPlantConfig, from cpsmc.plants.rigid.RigidCartParams and
# cpsmc.core.drivetrain.DCMotor, whose docstrings give units and reasons); the
# linearised dynamics match plant=ode plant.model=upright (cpsmc/plants/rigid.py).
defaults:
  - pymunk_schema
  - _self_
rod_length: ${plant.l}   # pivot to tip, m (ground contact, drawing)
