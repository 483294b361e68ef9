"""Compiled kernels (numba): arrays in, arrays out, importing nothing of atp but each other. The lowest layer:
numba compiles a called kernel into its caller, so the cache rules (cache.py) and the threading layer
(parallel.py) are the same for all of them; `python -m atp.warm_kernels` compiles them at install."""
