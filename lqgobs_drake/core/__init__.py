"""The numerical core: closed loop, prediction tables, geometry, membership, selection.

Plain vectorised numpy with Drake's matrix solvers; nothing here builds or runs a diagram.
See ``docs/method.md`` for the equations.
"""
