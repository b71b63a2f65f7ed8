"""The engine's speed for each build this host can run: lane width from the target.

The lanes kernel is compiled for numba's target, and its chunk width follows the
target's vectors (``kernels._target``). A user's machine often has narrower
vectors than the development host, so ``undertone bench`` times each build the
host can run, in the same run: the host's own, AVX2 + FMA (``haswell``, the
issue-14 reference build for desktops without AVX-512) and SSE2 only (``x86-64``,
the floor of every x86-64). Other builds run in a subprocess with numba's
``NUMBA_CPU_NAME`` and ``NUMBA_CPU_FEATURES=""`` (features from the name), the
first time after a cold compile of their own (kept in numba's cache, keyed by the
target, beside the host's).

    python -m undertone.engine.studies.builds [--quick]   # this process's build, JSON
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

from ..kernels import _target

ROW_PRESET = "violin-g"
ROW_RATE = 48000.0
ROW_BLOCK = 128


def host_builds(quick: bool) -> list:
    """(label, NUMBA_CPU_NAME or None for the host's own) of each build to time here."""
    triple, name, feats = _target.numba_target()
    builds = [("native", None)]
    if not triple.startswith("x86_64"):
        return builds
    bits, _ = _target.vector_bits(triple, name, feats)
    if bits >= 256:
        builds.append(("AVX2 (haswell)", "haswell"))
    if not quick:
        builds.append(("SSE2 (x86-64)", "x86-64"))
    return builds


def this_build(quick: bool) -> dict:
    """One voice and the 128-frame ceilings (float64 and float32 lanes) of the build numba
    targets in this process."""
    from ..kernels import string_lanes as SL
    from . import benchmark as B

    triple, name, feats = _target.numba_target()
    voice = B.per_voice_cost(ROW_PRESET, ROW_RATE, seconds=0.5 if quick else 1.0,
                             repeats=3 if quick else 5)
    row = {"target": name, "lane_width": SL.LANES, "lane_width_f32": SL.LANES32,
           "fma": _target.vector_bits(triple, name, feats)[1], "voice_ns": voice["ns_per_sample"]}
    for precision, suffix in (("float64", ""), ("float32", "_f32")):
        ceiling = B.polyphony_ceiling(ROW_BLOCK, seconds=1.0 if quick else 1.5, repeats=3,
                                      preset=ROW_PRESET, precision=precision)
        row["ceiling_128" + suffix] = ceiling["ceiling"]
        row["p99_us" + suffix] = ceiling.get("measured", {}).get("p99_us")
    return row


def other_build(cpu: str, quick: bool, timeout_s: float = 900.0) -> dict:
    """:func:`this_build` in a subprocess whose numba targets ``cpu``."""
    env = dict(os.environ, NUMBA_CPU_NAME=cpu, NUMBA_CPU_FEATURES="")
    cmd = [sys.executable, "-m", "undertone.engine.studies.builds"] + (["--quick"] if quick
                                                                       else [])
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout_s)
    if proc.returncode != 0:
        raise RuntimeError(f"the {cpu} build failed: {proc.stderr.strip()[-500:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m undertone.engine.studies.builds")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    print(json.dumps(this_build(args.quick)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
