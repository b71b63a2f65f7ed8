"""Numba kernels: the physics. Pure functions of arrays and scalars.

Nothing here imports from the rest of the engine. Every kernel is compiled with
the flags in ``_flags``; state lives in arrays the caller allocates once.
"""

import os as _os

from ._cache_guard import KERNELS_DIR as _KERNELS_DIR, drop_stale as _drop_stale

# midi_kernel reads its constants from engine/midi.py: a change there is a kernel change.
_drop_stale(_KERNELS_DIR, [_os.path.join(_os.path.dirname(_KERNELS_DIR), "midi.py")])
