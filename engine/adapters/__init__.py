"""Adapters at the edges: files, (later) audio devices and MIDI ports."""

import os as _os

from ..kernels._cache_guard import KERNELS_DIR as _KERNELS_DIR, drop_stale as _drop_stale
from ..kernels._flags import STRICT_MATH as _STRICT_MATH

# The JACK callbacks here are cached kernels that compile the kernels' code (and
# engine constants, e.g. the event layout) into them: a change there must drop them
# too (see kernels/_cache_guard.py).
_drop_stale(_os.path.dirname(_os.path.abspath(__file__)),
            [_KERNELS_DIR, _os.path.dirname(_KERNELS_DIR)], salt=f"strict_math={_STRICT_MATH}")
