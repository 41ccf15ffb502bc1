"""Commands beside the experiments: an animation of a run (:mod:`.animate`) and
the generated blocks of the docs (:mod:`.docs`).
"""
