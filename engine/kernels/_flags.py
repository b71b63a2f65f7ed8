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

STRICT_MATH = os.environ.get("UNDERTONE_STRICT_MATH", "") not in ("", "0")

FASTMATH = False if STRICT_MATH else {"reassoc", "contract"}

KERNEL = dict(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH)
