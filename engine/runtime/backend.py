"""The engine's compiled block, behind one small interface, from one of two back ends.

- ``NumbaKernels``: ``kernels.engine_block`` through numba's JIT (compiled, or loaded
  from numba's cache; on a cold cache helper processes compile its parts,
  ``runtime.prebuild``). Always available; numba is imported only when it is used.
- ``runtime.aot.NativeKernels``: the same kernels compiled ahead of time into a
  shared library for this host (built by ``undertone build-engine``); a start
  that finds one never imports numba.

Both take the engine's own arrays (``Engine._process_args``) and give the same
samples bit for bit (the library is numba's own code for this CPU). Each has
``width`` (strings per chunk of the lanes), ``init()`` (the voices' controls from the
global parameters), ``reset()`` and ``process(frames, out, rows, n)``.
"""

from __future__ import annotations

import numpy as np


def numba_width(dtype) -> int:
    """Strings per chunk numba's target gives modal data of ``dtype``."""
    from ..kernels.lanes_simd import width_of

    return width_of(dtype)


class NumbaKernels:
    """engine_block's kernels through numba, on the engine's arrays."""

    def __init__(self, engine):
        from ..kernels import engine_block

        self._eb = engine_block
        self._engine = engine
        self.width = numba_width(engine.lane_dtype)
        self.name = "numba"
        types = entry_types(engine)
        self.prebuild_status = self._prebuild(types)
        fill_parts(engine, types)

    @staticmethod
    def _prebuild(types: tuple) -> list:
        """On a cold numba cache, helper processes compile engine_process's parts while
        this process compiles engine_process itself (it calls them by address, so it
        needs none of them); the kernels init calls are among the parts, so waiting
        loads instead of compiling twice. Their exit statuses (empty when none was
        needed)."""
        from ..kernels import engine_block as eb
        from . import prebuild

        try:
            if not prebuild.enabled() or not prebuild.cache_writable(eb.engine_process):
                return []
            plans = prebuild.plans(eb.engine_process, types, eb.PREBUILD, eb.PREBUILD_NEEDS,
                                   eb.PART_OWN_TYPES)
            # any part missing (a start interrupted after engine_process was saved, say)
            if all(prebuild.is_cached(part, ptypes) is True
                   for plan in plans for (part, ptypes), _waits in plan):
                return []
            helpers = prebuild.Helpers(plans)
        except Exception:       # they only save time: without them everything compiles here
            return []
        try:
            eb.engine_process.compile(types)
        except BaseException:
            helpers.wait(timeout_s=0.0)         # stops them: their work is of no use now
            raise
        return helpers.wait()

    def init(self) -> None:
        e = self._engine
        self._eb.init_voices(e.gparam, e.phys, e.coef, e.lanes, e.lane_i, e.ist, e.fst, e.ctl,
                             e.tgt)

    def reset(self) -> None:
        e = self._engine
        self._eb.reset_engine(e.vinfo, e.vflt, e.vparam, e.chparam, e.eng, e.lanes, e.lane_i,
                              e.lane_f, e.body_lanes, e.ist, e.fst, e.ctl)

    def process(self, frames: int, out: np.ndarray, rows: np.ndarray, n: int) -> None:
        self._eb.engine_process(frames, out, rows, n, *self._engine._process_args)


def entry_types(engine) -> tuple:
    """numba's types of engine_process's arguments for ``engine``'s own arrays."""
    from . import prebuild

    out = np.zeros((0, engine.channels), dtype=np.float32)
    return prebuild.arg_types((0, out, engine.no_events, 0) + engine._process_args)


def part_types(part, types: tuple) -> tuple:
    """numba's types of ``part``'s arguments when engine_process has ``types``."""
    from ..kernels import engine_block
    from . import prebuild

    return prebuild.part_types(engine_block.engine_process, types, part,
                               engine_block.PART_OWN_TYPES)


def fill_parts(engine, types: tuple | None = None) -> None:
    """The block's parts, compiled (or loaded) for ``engine``'s arrays, into the table
    its callers reach them by (``kernels.part_table``): before numba's block runs."""
    from ..kernels import part_table

    part_table.fill(part_types, entry_types(engine) if types is None else types)
