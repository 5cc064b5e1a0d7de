"""Selection: the guiding path's candidates and the chosen target (``selection``), lateral
candidates (``lateral``) and the per-cycle policy that ties the core together (``policy``).
See ``docs/method.md`` §5 and §9.
"""
