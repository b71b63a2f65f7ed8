"""Drops the adapters' cached numba callbacks when a source they compile in changed.

The JACK and PortAudio callbacks here are cached kernels that compile the kernels'
code (and engine constants, e.g. the event layout) into them: a change there must
drop them too (see kernels/_cache_guard.py): the kernels, and the engine layers
whose constants they read. ``_native_jit`` imports this first, and every adapter with
numba code (``rt_kernels``, the tests' tools) imports ``_native_jit``, so the drop runs
before any of them loads; the adapters without numba code (the streams, files,
caches) never pay for it.
"""

import os

from ..kernels._flags import SALT
from ..kernels._cache_guard import KERNELS_DIR, drop_stale

_ENGINE_DIR = os.path.dirname(KERNELS_DIR)
drop_stale(os.path.dirname(os.path.abspath(__file__)),
           [KERNELS_DIR, _ENGINE_DIR] + [os.path.join(_ENGINE_DIR, layer)
                                         for layer in ("model", "runtime", "midi")],
           salt=SALT)
