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
        from ..kernels import engine_block, part_table
        from . import prebuild

        self._eb = engine_block
        self._engine = engine
        self.width = numba_width(engine.lane_dtype)
        self.name = "numba"
        out = np.zeros((0, engine.channels), dtype=np.float32)
        types = prebuild.arg_types((0, out, engine.no_events, 0) + engine._process_args)
        self.prebuild_status = self._prebuild(types)
        # The block's parts are called through their addresses (kernels.part_table):
        # compiled (or loaded) for this engine's arrays before it runs.
        part_table.fill(lambda part: prebuild.part_types(
            engine_block.engine_process, types, part, engine_block.PART_OWN_TYPES))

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
            if prebuild.is_cached(eb.engine_process, types) is not False:
                return []
            helpers = prebuild.Helpers(prebuild.plans(eb.engine_process, types, eb.PREBUILD,
                                                      eb.PREBUILD_NEEDS, eb.PART_OWN_TYPES))
        except Exception:       # they only save time: without them everything compiles here
            return []
        try:
            eb.engine_process.compile(types)
        finally:
            status = helpers.wait()
        return status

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

