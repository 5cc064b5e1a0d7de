"""Moving obstacles: known and tracked motions on relative tables (``moving``), the risk split
of a world (``moving_world``), the peers of a team tested in groups (``ball_group``) and the
constant-velocity tracker (``tracking``). See ``docs/method.md`` §9.
"""
