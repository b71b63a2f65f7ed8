"""``undertone build-engine``: the engine compiled ahead of time for this machine.

Later starts (``Engine.activate``: renders of MIDI files, ``undertone bench``'s
start-up probe, hosts of the Python engine) find the library and run the engine's
block through it without importing numba; see ``engine.runtime.aot``. The samples
are the same as numba's own, bit for bit. Building takes a minute or more, once per
machine and install (a change of the kernels, numba or Python needs a new build,
and until then starts use numba as before). Needs a C compiler.
"""

from __future__ import annotations

import time


def register(sub) -> None:
    p = sub.add_parser("build-engine", help="compile the engine for this CPU: quicker starts",
                       description="Compile the engine's kernels ahead of time for this "
                                   "machine's CPU into a library that later starts load "
                                   "instead of importing numba (same samples). Needs a C "
                                   "compiler; a minute or more, once.")
    p.add_argument("--force", action="store_true", help="build again even if one is there")
    p.add_argument("--remove", action="store_true",
                   help="remove the built libraries instead (starts use numba again)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..engine.adapters import engine_lib
    from ..engine.runtime import aot

    if args.remove:
        for path in engine_lib.remove():
            print(f"removed {path}")
        return 0
    say = (lambda *_: None) if args.quiet else (lambda text: print(text, flush=True))
    if aot.built() and not args.force:
        print(f"up to date: {aot.paths()[0]}")
        return 0
    t0 = time.perf_counter()
    path = engine_lib.build(force=args.force, progress=say)
    print(f"wrote {path} ({time.perf_counter() - t0:.1f} s)")
    return 0
