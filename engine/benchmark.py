"""Speed measurements (benchmarks, not tests): per-voice cost and start-up time.

Every figure is a median over repeated runs, with the spread (min, max), so a
noisy virtual machine shows as spread rather than as a wrong number.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import time

import numpy as np

from . import params as P
from . import presets
from .voice import BowedString

BLOCK = 128


def per_voice_cost(preset_name: str = "violin-g", sample_rate_hz: float = 48000.0, *,
                   seconds: float = 1.0, repeats: int = 5, block: int = BLOCK) -> dict:
    """ns per sample of one bowed string (string, bow, body) in ``block``-frame calls."""
    pre = presets.load(preset_name)
    voice = BowedString(pre)
    voice.activate(sample_rate_hz, block)
    row = np.array(P.defaults())
    for key, value in pre.bow.items():
        row[P.param(key).id] = value
    voice.set_controls(row)
    voice.targets[:] = row
    n_blocks = max(1, int(seconds * sample_rate_hz) // block)
    for _ in range(n_blocks // 4 + 1):   # settle into steady bowing before timing
        voice.process(block)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        for _ in range(n_blocks):
            voice.process(block)
        times.append((time.perf_counter_ns() - t0) / (n_blocks * block))
    ns = statistics.median(times)
    return {
        "preset": preset_name, "sample_rate_hz": sample_rate_hz, "block": block,
        "modes": voice.mode_count, "ns_per_sample": ns,
        "ns_per_sample_min": min(times), "ns_per_sample_max": max(times),
        "real_time_factor": 1e9 / (ns * sample_rate_hz), "repeats": repeats,
    }


STARTUP_SCRIPT = """
import sys
from engine import presets
from engine.voice import BowedString
v = BowedString(presets.load("violin-g"))
v.activate(48000, 128)
v.process(128)
print("first-block", flush=True)
"""


def start_up_s(*, repeats: int = 3, cache_dir: str | None = None) -> dict:
    """Seconds from spawning a fresh interpreter to its first processed block."""
    env = dict(os.environ)
    if cache_dir:
        env["NUMBA_CACHE_DIR"] = cache_dir
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = subprocess.run([sys.executable, "-c", STARTUP_SCRIPT], cwd=root, env=env,
                             capture_output=True, text=True, timeout=300)
        if "first-block" not in out.stdout:
            raise RuntimeError(f"start-up probe failed: {out.stderr.strip()[-300:]}")
        times.append(time.perf_counter() - t0)
    return {"seconds": statistics.median(times), "min": min(times), "max": max(times),
            "repeats": repeats}
