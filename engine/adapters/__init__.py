"""Adapters at the edges: files, (later) audio devices and MIDI ports."""

import os as _os

from ..kernels._flags import SALT as _SALT
from ..kernels._cache_guard import KERNELS_DIR as _KERNELS_DIR, drop_stale as _drop_stale

# The JACK callbacks here are cached kernels that compile the kernels' code (and
# engine constants, e.g. the event layout) into them: a change there must drop them
# too (see kernels/_cache_guard.py): the kernels, and the engine layers whose
# constants they read.
_ENGINE_DIR = _os.path.dirname(_KERNELS_DIR)
_drop_stale(_os.path.dirname(_os.path.abspath(__file__)),
            [_KERNELS_DIR, _ENGINE_DIR] + [_os.path.join(_ENGINE_DIR, layer)
                                           for layer in ("model", "runtime", "midi")],
            salt=_SALT)
