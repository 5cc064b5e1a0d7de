"""The compiled (numba) kernels and their compilation: ``jit`` owns the compiler options and
the cache policy; ``ball_distance``, ``pair_kernel``, ``region_kernel`` and ``risk_kernel`` are
the kernels. The numpy modules of the core call compiled code through this subpackage only.
"""
