"""The real-time callbacks' C entries, from the engine library or from numba (no numba here).

Every entry the streams need (JACK's and PortAudio's callbacks, and the main-thread
sides of the rings: posting rows, pushing a MIDI message, resetting the MIDI
translator) is a C function of ``rt_kernels``, named by its key in
``callback_layout.ENTRY_NAMES``. :func:`entries` gives them for an engine of one
precision from one of two back ends:

- ``"aot"``: the engine library (``undertone build-engine``) holds them compiled
  ahead of time for this host, float64 lanes only. Looking them up costs a dlsym
  each, so ``undertone play`` with a library never imports numba.
- ``"numba"``: ``rt_kernels`` compiled (or loaded from numba's cache) behind
  ``_native_jit.CEntryPoint``, one entry on first use.

Both are numba's own code for the same sources, so the same samples bit for bit
(tests/test_aot.py compares them). The main-thread sides are called through
ctypes whichever back end runs (ctypes releases the GIL for the call).
[main-thread]
"""

from __future__ import annotations

import ctypes

import numpy as np

from ..runtime import aot
from .callback_layout import ENTRY_NAMES, ENTRY_SIGNATURES, LIBRARY_PRECISION, library_entry

_CTYPES = {"void": None, "i32": ctypes.c_int32, "u32": ctypes.c_uint32, "i64": ctypes.c_int64,
           "ulong": ctypes.c_ulong, "ptr": ctypes.c_void_p}


def c_type(key: str):
    """The ctypes function type of entry ``key`` (callback_layout.ENTRY_SIGNATURES), to
    call its address from Python."""
    result, args = ENTRY_SIGNATURES[key]
    return ctypes.CFUNCTYPE(_CTYPES[result], *(_CTYPES[code] for code in args))


_POST = c_type("post")
_MRING_PUSH = c_type("mring_push")
_TRANSLATOR_RESET = c_type("translator_reset")


class LibraryEntry:
    """One exported function of the engine library: its name and address (valid for the
    whole process: ctypes never unloads a library it loaded)."""

    def __init__(self, name: str, address: int):
        self.name = name
        self.address = address


class Entries:
    """The C entries for engines of one precision, and the main-thread calls on them.

    ``backend``: "aot" (``library``: the engine library's entries by key) or "numba"
    (``library`` None). ``get(key)``: the entry (``.address`` for C); :meth:`post`,
    :meth:`mring_push` and :meth:`reset_translator` call the rings' and the
    translator's main-thread sides."""

    def __init__(self, precision: str, library: dict | None):
        self.precision = precision
        self._lib = library
        self.backend = "aot" if library is not None else "numba"
        self._made: dict = {}
        self._post = _POST(self.get("post").address)
        self._mring_push = _MRING_PUSH(self.get("mring_push").address)
        self._reset = _TRANSLATOR_RESET(self.get("translator_reset").address)

    def get(self, key: str):
        """The entry for ``key`` of ENTRY_NAMES (float32 engines: the "_f32" twin)."""
        if self.precision == "float32" and key + "_f32" in ENTRY_NAMES:
            key += "_f32"
        if key not in self._made:
            if self._lib is not None:
                self._made[key] = self._lib[key]
            else:
                self._made[key] = _numba_entry(key)
        return self._made[key]

    def post(self, ctr: np.ndarray, post: np.ndarray, rows: np.ndarray) -> int:
        """Publish ``rows`` (n x EV_FIELDS float64, C order) to the callback's post ring;
        how many fitted."""
        return int(self._post(ctr.ctypes.data, post.ctypes.data, post.shape[0],
                              rows.ctypes.data, rows.shape[0]))

    def mring_push(self, ctr, mt, mb, t_ns: int, msg: np.ndarray, size: int) -> int:
        """[MIDI-thread] One message into the MIDI ring: callback_layout.MR_PUSHED, or with
        the ring full MR_DROPPED (a note-less message, counted) or MR_WAIT (a note message:
        try again)."""
        if mt.shape[0] != mb.shape[0] or size > msg.shape[0]:
            raise ValueError("MIDI ring arrays of different lengths, or a short message buffer")
        return int(self._mring_push(ctr.ctypes.data, mt.ctypes.data, mb.ctypes.data,
                                    mt.shape[0], t_ns, msg.ctypes.data, size))

    def reset_translator(self, tstate: np.ndarray, tfloat: np.ndarray) -> None:
        """The MIDI translator's reset (no notes, bends, RPNs), its drop count cleared."""
        self._reset(tstate.ctypes.data, tstate.shape[0], tfloat.ctypes.data, tfloat.shape[0])


def _library_entries(lib) -> dict | None:
    """``lib``'s entries by key, or None when it lacks one of them."""
    found = {}
    for key, name in ENTRY_NAMES.items():
        address = lib.address_of(name)
        if address:
            found[key] = LibraryEntry(name, address)
    needed = [k for k in ENTRY_NAMES if library_entry(k)]
    return found if all(k in found for k in needed) else None


_NUMBA: dict = {}        # never dropped: C may hold their addresses as long as we run


def _numba_entry(key: str):
    if key not in _NUMBA:
        from . import _native_jit as NJ
        from . import rt_kernels as RK

        kernel, argtypes, void = RK.ENTRIES[key]
        _NUMBA[key] = NJ.CEntryPoint(kernel, argtypes, "undertone_" + key, void_return=void)
    return _NUMBA[key]


_CACHE: dict = {}        # by (precision, library): a library built later is used later


def entries(precision: str = "float64", lane_width: int | None = None) -> Entries:
    """The entries for engines of ``precision``: the engine library's when one is built
    for this host and holds them (float64 lanes; and chunks of ``lane_width`` strings,
    the engine's, when given), else numba's."""
    lib = aot.find(np.dtype(LIBRARY_PRECISION)) if precision == LIBRARY_PRECISION else None
    if lib is not None and lane_width is not None and lib.width != lane_width:
        lib = None
    key = (precision, None if lib is None else str(lib.path))
    if key not in _CACHE:
        found = _library_entries(lib) if lib is not None else None
        _CACHE[key] = Entries(precision, found)
    return _CACHE[key]
