"""Geometry: the obstacle primitives (``shapes``), their broad phase (``broadphase``), many
primitives as arrays (``pairs``) and the rigorous Gaussian probabilities of a primitive
(``exact``). See ``docs/method.md`` §3.
"""
