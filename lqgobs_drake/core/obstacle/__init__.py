"""The LQG-Obstacle of van den Berg et al. (ICRA 2012, §IV) and its bounds: the membership
test of a static world (``obstacle``), its exact bound (``exact_bound``) and the
prediction-region obstacle of the limits (``region``). See ``docs/method.md`` §4 and §9.
"""
