"""Shared helpers: render a preset under constant bowing and measure it."""

from __future__ import annotations

import atexit
import functools
import os
import shutil
import sys
import tempfile

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

# The tests see the built-in presets only: the developer's own user folder and
# UNDERTONE_PRESET_DIR stay out (subprocesses inherit this environment).
os.environ["XDG_DATA_HOME"] = tempfile.mkdtemp(prefix="undertone-test-data-")
os.environ.pop("UNDERTONE_PRESET_DIR", None)
# ... and no engine library the developer built (undertone build-engine): engines run
# numba's kernels unless a test builds a library itself (tests/test_aot.py).
os.environ["UNDERTONE_AOT_DIR"] = tempfile.mkdtemp(prefix="undertone-test-aot-")
atexit.register(shutil.rmtree, os.environ["UNDERTONE_AOT_DIR"], True)

from undertone.engine.studies import analysis as A  # noqa: E402
from undertone.engine.model import presets
from undertone.engine.runtime import render as R  # noqa: E402

SETTLE_S = 1.0     # PHYSICS.md 6: near boundaries motion takes about a second to settle


@functools.lru_cache(maxsize=64)
def bowed(preset_name, *, force_n=None, depth_mm=None, speed_mps=0.1, beta=0.1,
          pitch=0.0, duration_s=2.5, rate=48000.0):
    """Render steady bowing and return (result, measurements after settling)."""
    pre = presets.load(preset_name)
    controls = R.constant_controls(pre, force_n=force_n, pressing_depth_mm=depth_mm,
                                   speed_mps=speed_mps, beta=beta, pitch_semitones=pitch)
    res = R.render(pre, controls, duration_s, rate, keep_probe=True)
    a = int(SETTLE_S * rate)
    f0 = res.nominal_f0_hz
    regime = A.classify(res.bow_velocity_mps[a:], res.stick[a:], rate, f0, settle_s=0.0,
                        bow_speed_mps=res.bow_speed_mps[a:])
    audio = A.analyze_audio(res.body[a:], rate, f0)
    bridge = A.analyze_audio(res.bridge[a:], rate, f0)
    return res, regime, audio, bridge


@pytest.fixture
def render_bowed():
    return bowed


# Live tests (marker ``live``) run again (three runs at most) when they fail while JACK's
# driver itself was waking late: see rt_tools/noise.py. (tests/ on the path: some tests import this
# file from a subprocess.)
if os.path.dirname(os.path.abspath(__file__)) not in sys.path:
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from rt_tools.noise import pytest_runtest_protocol, pytest_terminal_summary  # noqa: E402,F401
