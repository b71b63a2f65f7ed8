"""Compilation flags shared by every kernel (one place, so they cannot drift).

``fastmath`` is limited to re-association and FMA contraction: that lets LLVM
vectorise the modal sums (a plain float reduction is a serial chain). It never
assumes no-NaN/no-Inf, so instability stays detectable. tests/test_fastmath.py
renders with UNDERTONE_STRICT_MATH=1 (IEEE order, no contraction) and checks that
the physics (regime, slips per period, pitch) is unchanged.

``error_model="numpy"`` removes numba's Python-exception paths from divisions;
those would need the GIL in a real-time callback (shared/REALTIME.md).
"""

import os

from numba.extending import register_jitable

from . import compile_notice
from ._cache_guard import KERNELS_DIR, drop_stale

STRICT_MATH = os.environ.get("UNDERTONE_STRICT_MATH", "") not in ("", "0")

# numba's cache key leaves out the compile flags (UNDERTONE_STRICT_MATH) and the
# package name the kernels were imported under (a cached kernel re-imports its
# module by that name: a cache written as engine.kernels fails as undertone's).
# Every numba kernel module imports this one first, so the stale cache is gone
# before any kernel loads from it.
SALT = f"strict_math={STRICT_MATH} package={__name__.rsplit('.', 1)[0]}"
drop_stale(KERNELS_DIR, salt=SALT)
compile_notice.install()

FASTMATH = False if STRICT_MATH else {"reassoc", "contract"}

# No cfunc wrapper: nothing takes a kernel's C address (the JACK callback calls
# engine_process as compiled code).
KERNEL = dict(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, no_cfunc_wrapper=True)

# A part of a kernel, compiled (and cached) on its own so that a cold start can compile
# parts side by side (engine.prebuild). Kernels call it; Python must not: it has no
# Python entry point (numba would jump to a missing one), which saves compiling one
# for its many array arguments (tests/test_prebuild.py checks no Python code calls one).
PART = dict(KERNEL, no_cpython_wrapper=True)


def helper(fn=None, *, fastmath=FASTMATH):
    """A piece of a kernel, compiled into each kernel that calls it (KERNEL's flags;
    ``helper(fastmath=False)`` for strict kernels).

    Not an entry point: no Python wrapper and no cache files of its own (its code is
    cached inside its callers), and one compilation for int64 arguments where a
    plain njit function would be compiled again for every integer constant a
    caller passes (numba types constants as literals): that and the wrappers were
    half of the cold start. Called from Python it runs as plain Python.
    """
    def wrap(f):
        return register_jitable(nogil=True, error_model="numpy", fastmath=fastmath,
                                no_cfunc_wrapper=True)(f)
    return wrap(fn) if fn is not None else wrap
