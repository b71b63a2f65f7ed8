"""The lanes engine's modal pass alone, against issue 14's per-string budget.

    python benchmarks/modal_pass.py [--preset violin-g] [--rate 48000] [--c-ns NS | --c-ref]
    NUMBA_CPU_NAME=haswell NUMBA_CPU_FEATURES="" python benchmarks/modal_pass.py   # AVX2 build

Times ``lanes_simd.modal_pass`` (one sample of every mode of one chunk) in a compiled
loop, for float64 and float32 lanes at the target's width, with the preset's mode
count and its modes' own coefficients: ns per chunk-sample, per string-sample and,
where the clock is known, cycles per mode (one vector of the chunk's strings).

A ceiling of ``ratio`` times the C-reference voices at p99 < 50 % of the period
leaves every string ``C ns / ratio`` per sample at p99 (the period cancels out).
With ``--c-ns`` (or ``--c-ref``, which builds and times the C reference here), the
pass's share of that budget is printed: what is left is all the rest of a sample
(bow, FIR, body, output, the block's bookkeeping) plus the host's p99 spread.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT)]

from numba import njit  # noqa: E402

from undertone.engine.kernels import _target, lanes_layout as LL, lanes_simd as LS  # noqa: E402
from undertone.engine.model import presets  # noqa: E402
from undertone.engine.studies import benchmark as B  # noqa: E402

TARGETS = {"float64": 4.0, "float32": 6.0}     # issue 14's AVX2 ratios
KICK_N = 1e-3                                  # a steady kick: states stay normal numbers


@njit(nogil=True)
def _run(steps, groups, lanes, lane_f, kick_off, acc_off):
    par = 0
    for _ in range(steps):
        LS.modal_pass(groups, lanes, 0, par, lane_f, kick_off, acc_off)
        par = 1 - par
    return lane_f[0, acc_off]


def _chunk(pre, rate: float, dtype):
    """One chunk of identical strings with the preset's modes (stable, decaying
    coefficients; float32 in its difference form), and its lane_f with a kick."""
    width = LS.width_of(dtype)
    modes = pre.string.mode_count(rate)
    padded = LL.padded_modes(modes)
    lanes = LL.aligned_zeros((1, padded * LL.mode_stride(width)), dtype=dtype)
    rows = lanes[0].reshape(padded, LL.ROWS, width)
    for j in range(modes):
        f = pre.string.partial_hz(j + 1)
        w = 2.0 * math.pi * f / rate
        r = math.exp(-math.log(1000.0) / (pre.string.t60_at(f) * rate))   # the mode's T60
        a, b = 2.0 * r * math.cos(w), r * r
        if dtype == np.float32:
            a, b = 1.0 - b, 1.0 + b - a                             # g, c
        rows[j, LL.R_A, :] = a
        rows[j, LL.R_B, :] = b
        rows[j, LL.R_PHI, :] = math.sin((j + 1) * math.pi * pre.bow["bow_beta"])
        rows[j, LL.R_W, :] = 1.0 / (j + 1)
    lane_f = LL.aligned_zeros((1, LL.lane_f_size(width)))
    lane_f[0, LL.LF_KICK * width:(LL.LF_KICK + 1) * width] = KICK_N
    return modes, padded, width, lanes, lane_f


def time_pass(pre, rate: float, dtype, steps: int, repeats: int) -> dict:
    modes, padded, width, lanes, lane_f = _chunk(pre, rate, dtype)
    args = (padded // LL.GROUP, lanes, lane_f, LL.LF_KICK * width, LL.LF_VF * width)
    _run(100, *args)
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        _run(steps, *args)
        runs.append((time.perf_counter_ns() - t0) / steps)
    ns = float(np.median(runs))
    clock = B.core_clock_ghz()
    return {"precision": np.dtype(dtype).name, "width": width, "modes": modes,
            "padded_modes": padded, "ns_per_chunk_sample": ns,
            "ns_per_string_sample": ns / width, "runs": runs,
            "cycles_per_mode": None if clock is None else ns * clock / padded}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python benchmarks/modal_pass.py")
    ap.add_argument("--preset", default="violin-g")
    ap.add_argument("--rate", type=float, default=48000.0)
    ap.add_argument("--steps", type=int, default=200000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--c-ns", type=float, default=None,
                    help="the C reference's ns per sample in this run (for the budget)")
    ap.add_argument("--c-ref", action="store_true", help="build and time the C reference")
    args = ap.parse_args(argv)
    pre = presets.load(args.preset)
    c_ns = args.c_ns
    if args.c_ref:
        from undertone.engine.studies import c_reference as CR
        c_ns = CR.c_reference_ns(seconds=2.0, repeats=3)["ns_per_sample"]
        print(f"C reference {c_ns:.1f} ns/sample")
    _, name, _ = _target.numba_target()
    for dtype in (np.float64, np.float32):
        r = time_pass(pre, args.rate, dtype, args.steps, args.repeats)
        cyc = "" if r["cycles_per_mode"] is None else \
            f", {r['cycles_per_mode']:.2f} cycles per mode at the reported clock"
        line = (f"{name} {r['precision']} width {r['width']}: {r['modes']} modes "
                f"({r['padded_modes']} padded), {r['ns_per_chunk_sample']:.1f} ns per "
                f"chunk-sample, {r['ns_per_string_sample']:.1f} ns per string-sample{cyc}")
        if c_ns:
            ratio = TARGETS[r["precision"]]
            budget = c_ns / ratio
            line += (f"; ratio {ratio:g} leaves {budget:.1f} ns per string-sample at p99, "
                     f"the pass alone takes {100 * r['ns_per_string_sample'] / budget:.0f} %")
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
