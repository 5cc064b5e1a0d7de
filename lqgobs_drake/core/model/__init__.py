"""The linear model and its tables: the LQG closed loop (``linear``), the prediction tables of
its mean and covariance (``prediction``, ``sampled_data``), the matrix numerics they rest on
(``numerics``) and the actuation and speed limits (``limits``). See ``docs/method.md`` §1–2.
"""
