"""Numba kernels: the physics. Pure functions of arrays and scalars.

Nothing here imports from the rest of the engine. Every kernel is compiled with
the flags in ``_flags`` (importing it also drops a stale numba cache, see
``_cache_guard``); state lives in arrays the caller allocates once. The layouts of
those arrays (``modal_layout``, ``lanes_layout``, ``block_layout``) are plain
numbers: importing this package or them does not import numba.
"""
