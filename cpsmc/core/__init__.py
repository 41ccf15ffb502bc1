"""The science: the cart-pole's parameters and equations of motion
(:mod:`.model`), the normal form, sliding surface and equivalent control
(:mod:`.surface`), scenario events (:mod:`.scenarios`), the paper's metrics
(:mod:`.metrics`) and the DC-motor drivetrain (:mod:`.drivetrain`). No Hydra, no
OmegaConf, no I/O.
"""
