"""The preset library: every preset loads, has a demo, and its demo sounds as declared.

Each preset's [demo] names a file under presets/: a gesture (.toml, for a
single string) or a MIDI file (.mid, for an instrument), a steady stretch
[start_s, end_s] and what that stretch must measure: ``expect_pitch_hz``
(within +-10 cents) or, for undertone presets, ``expect_ratio`` of the
measured pitch to ``nominal_f0_hz`` (within 3 %). The MIDI files are written
by presets/demos/make_midi.py; the committed files must be what it writes.
"""

from __future__ import annotations

import functools
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from engine import analysis as A
from engine import gesture as G
from engine import midifile, presets
from engine import render as R
from engine.render_midi import render_midi

ROOT = Path(__file__).resolve().parent.parent
PRESETS = ROOT / "presets"
DEMOS = PRESETS / "demos"
MAKE_MIDI = DEMOS / "make_midi.py"

MIN_PRESETS = 16
RATE = 48000.0
BLOCK = 128
TAIL_S = 0.5                 # ring-out after a MIDI demo's last event (not measured)
PITCH_TOL_CENTS = 10.0
RATIO_TOL = 0.03             # relative
SILENCE_DBFS = -50.0
MIN_STRETCH_S = 1.0
MAX_GESTURE_S = 5.0
MAX_MIDI_S = 6.0

NAMES = presets.available()


def _demo_file(inst) -> Path:
    return PRESETS / inst.demo


@functools.lru_cache(maxsize=None)
def demo_audio(name: str) -> np.ndarray:
    """The preset's demo rendered at 48 kHz (float64, mono), rendered once per session."""
    inst = presets.load_instrument(name)
    path = _demo_file(inst)
    if path.suffix == ".mid":
        out = render_midi(inst, str(path), sample_rate_hz=RATE, block_size=BLOCK, tail_s=TAIL_S)
        return out[:, 0].astype(np.float64)
    g = G.load(str(path))
    pre = presets.load(name)
    controls = G.GestureControls(g, pre.string, RATE, pre.bow)
    res = R.render(pre, controls, g.duration_s, RATE)
    return res.output(g.output or inst.output)


def measured_pitch_hz(name: str) -> float:
    inst = presets.load_instrument(name)
    x = demo_audio(name)
    a, b = (int(round(inst.expect[k] * RATE)) for k in ("start_s", "end_s"))
    return A.pitch_hz(x[a:b], RATE)


def test_library_has_enough_presets():
    assert len(NAMES) >= MIN_PRESETS, NAMES


@pytest.mark.parametrize("name", NAMES)
def test_preset_loads_with_description_and_demo(name):
    inst = presets.load_instrument(name)
    assert inst.description.strip(), f"{name}: empty description"
    assert inst.demo, f"{name}: no [demo] file"
    path = _demo_file(inst)
    assert path.is_file(), f"{name}: demo file {path} does not exist"
    assert path.suffix in (".mid", ".toml"), path
    e = inst.expect
    assert "start_s" in e and "end_s" in e, f"{name}: [demo] needs start_s and end_s"
    assert e["end_s"] - e["start_s"] >= MIN_STRETCH_S
    by_pitch = "expect_pitch_hz" in e
    by_ratio = "expect_ratio" in e and "nominal_f0_hz" in e
    assert by_pitch != by_ratio, (f"{name}: [demo] declares expect_pitch_hz, or expect_ratio "
                                  f"with nominal_f0_hz (exactly one)")
    if path.suffix == ".toml":
        g = G.load(str(path))
        assert g.duration_s <= MAX_GESTURE_S
        assert e["end_s"] <= g.duration_s
        assert g.preset in (None, name), f"{path.name} is written for {g.preset}, not {name}"
    else:
        song = midifile.load(str(path))
        assert song.duration_s <= MAX_MIDI_S
        assert e["end_s"] <= song.duration_s


@pytest.mark.parametrize("name", NAMES)
def test_demo_renders_and_meets_its_declared_pitch(name):
    inst = presets.load_instrument(name)
    x = demo_audio(name)
    assert x.size and np.all(np.isfinite(x)), f"{name}: non-finite samples"
    peak = float(np.max(np.abs(x)))
    assert peak > 10.0 ** (SILENCE_DBFS / 20.0), f"{name}: demo is silent (peak {peak:.2g})"
    f = measured_pitch_hz(name)
    assert math.isfinite(f), f"{name}: no pitch in the demo's stretch"
    e = inst.expect
    if "expect_pitch_hz" in e:
        cents = 1200.0 * math.log2(f / e["expect_pitch_hz"])
        assert abs(cents) <= PITCH_TOL_CENTS, (
            f"{name}: measured {f:.2f} Hz, declared {e['expect_pitch_hz']:g} Hz ({cents:+.1f} cents)")
    else:
        ratio = f / e["nominal_f0_hz"]
        assert ratio == pytest.approx(e["expect_ratio"], rel=RATIO_TOL), (
            f"{name}: measured ratio {ratio:.4f}, declared {e['expect_ratio']:g}")


def test_midi_demo_files_are_what_make_midi_writes():
    run = subprocess.run([sys.executable, str(MAKE_MIDI), "--check"], capture_output=True,
                         text=True, cwd=ROOT)
    assert run.returncode == 0, run.stdout + run.stderr


def test_every_midi_demo_file_is_generated_and_used():
    sys.path.insert(0, str(DEMOS))
    try:
        import make_midi
    finally:
        sys.path.remove(str(DEMOS))
    on_disk = {p.name for p in DEMOS.glob("*.mid")}
    assert on_disk == set(make_midi.DEMOS), "a .mid file not written by make_midi.py, or missing"
    used = {Path(presets.load_instrument(n).demo).name for n in NAMES}
    assert set(make_midi.DEMOS) <= used, f"unused MIDI demos: {set(make_midi.DEMOS) - used}"
