"""The engines that advance a closed loop: the one control loop over any cart and
clock (:mod:`.control_loop`), the fused compiled engine of a simulated run
(:mod:`.closed_loop`), batched lanes (:mod:`.batch`), the session that drives a
cart over CAN or a wall clock (:mod:`.session`) and what an injected fault led to
(:mod:`.outcomes`). Knows plants, controllers and carts; knows no config files.
"""
