"""Numba kernels: the physics. Pure functions of arrays and scalars.

Nothing here imports from the rest of the engine. Every kernel is compiled with
the flags in ``_flags``; state lives in arrays the caller allocates once.
"""
