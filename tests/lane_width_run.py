"""Plays a fixed set of notes through the engine and keeps every voice's bow-point
velocity and stick state, for tests/test_lane_widths.py.

Run in the test's own process (the host's lane width) and as a script in
subprocesses with another numba target (``NUMBA_CPU_NAME`` / ``NUMBA_CPU_FEATURES``),
so that the same physics can be compared across lane widths:

    python tests/lane_width_run.py OUT.npz
"""

import dataclasses
import sys

import numpy as np

FS = 48000.0
BLOCK = 128
SECONDS = 1.2
# (preset, keys played together at sample 0): four strings of a violin at once (one
# or two chunks by width), the undertone preset's ALF-2, and a poly chord whose
# voices are spread over chunks by allocation (compared by key, not voice index).
CASES = (("violin", (55, 64, 71, 79)),
         ("kimura-octave", (55,)),
         ("poly-pad", (43, 50, 55, 59, 62)))
# ... and with float32 lanes (chunks twice as wide), stored as "f32-<preset>/..."
F32_CASES = (("violin", (55, 64, 71, 79)),
             ("kimura-octave", (55,)))


def play(name: str, keys, precision: str = "float64", fs: float = FS) -> dict:
    from undertone.engine.kernels import engine_block as EB
    from undertone.engine.kernels import string_lanes as SL
    from undertone.engine.model import presets
    from undertone.engine.runtime.engine import Engine
    from undertone.engine.runtime.events import EventBuffer

    inst = presets.load_instrument(name)
    eng = Engine(inst, precision)
    eng.activate(fs, BLOCK, 1)
    n_blocks = int(SECONDS * fs) // BLOCK
    nv = eng.vinfo.shape[0]
    vel = np.zeros((nv, n_blocks * BLOCK))
    stick = np.zeros((nv, n_blocks * BLOCK), dtype=np.uint8)
    out = np.zeros((BLOCK, 1), dtype=np.float32)
    for b in range(n_blocks):
        ev = EventBuffer()
        if b == 0:
            for key in keys:
                ev.note_on(0, key, 0.8)
        eng.process(out, ev)
        vel[:, b * BLOCK:(b + 1) * BLOCK] = eng.probe_v[:nv, :BLOCK]
        stick[:, b * BLOCK:(b + 1) * BLOCK] = eng.probe_stick[:nv, :BLOCK]
    voice_keys = eng.vinfo[:nv, EB.V_KEY].astype(np.int64)
    by_key = np.array([int(np.flatnonzero(voice_keys == k)[0]) for k in keys])
    return {"vel": vel[by_key], "stick": stick[by_key], "lanes": eng.lane_width}


def run_all() -> dict:
    result = {}
    for name, keys in CASES:
        for field, value in play(name, keys).items():
            result[f"{name}/{field}"] = value
    for name, keys in F32_CASES:
        for field, value in play(name, keys, "float32").items():
            result[f"f32-{name}/{field}"] = value
    return result


if __name__ == "__main__":
    np.savez(sys.argv[1], **run_all())
