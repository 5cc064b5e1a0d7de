"""Drake ``LeafSystem`` s: thin wrappers around the numerical core, for every robot.

``estimators`` (continuous and discrete steady-state Kalman filters), ``selector`` (the
LQG-Obstacle selector), ``controller`` (the LQG law), ``ground_truth`` (robot pose in the
SceneGraph, clearance from Drake's signed distances), ``faults`` (sensor fault injection over
sensor groups), ``noise`` (seeded white-noise sources). Robot-specific plants and sensors
live with their robot in ``robots``.
"""
