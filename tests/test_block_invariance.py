"""A render does not depend on the block size it was computed in."""

import numpy as np
import pytest

from undertone.engine.runtime import gesture as G
from undertone.engine.model import presets
from undertone.engine.runtime import render as R

GESTURE = {
    "point": [
        {"time_s": 0.0, "bow_force_n": 0.4, "bow_speed_mps": 0.1, "bow_beta": 0.1, "note": 55},
        {"time_s": 0.05, "bow_force_n": 1.8, "ramp": "step"},
        {"time_s": 0.12, "bow_speed_mps": -0.2, "ramp": "linear", "note": 62},
        {"time_s": 0.2, "bow_force_n": 0.3, "bow_beta": 0.06, "ramp": "exponential"},
        {"time_s": 0.25, "bow_contact": 0.0, "ramp": "step", "output_gain_db": -6.0},
        {"time_s": 0.3, "bow_contact": 1.0, "freq_hz": 240.0, "ramp": "step"},
    ],
    "duration_s": 0.35,
}


def render_in_blocks(block):
    pre = presets.load("violin-g")
    g = G.from_dict(GESTURE, "<test>")
    controls = G.GestureControls(g, pre.string, 48000.0, pre.bow)
    return R.render(pre, controls, g.duration_s, 48000.0, block_size=block, keep_probe=True)


@pytest.fixture(scope="module")
def reference():
    return render_in_blocks(1)


@pytest.mark.parametrize("block", [3, 64, 1000])
def test_same_samples_for_any_block_size(reference, block):
    other = render_in_blocks(block)
    for name in ("body", "bridge", "bow_velocity_mps"):
        a, b = getattr(reference, name), getattr(other, name)
        assert a.shape == b.shape
        assert np.max(np.abs(a - b)) <= 1e-9, name
    assert np.array_equal(reference.stick, other.stick)


def test_the_gesture_really_moves_the_sound(reference):
    # Guard against a trivially silent render passing the comparison above.
    x = reference.body
    assert np.max(np.abs(x)) > 1e-3
    assert np.any(reference.stick[: int(0.05 * 48000)] == 1)


# --- the engine: a released string goes idle on the same sample at any block size -----
ENGINE_RATE = 48000


def _engine_in_blocks(blocks, precision="float64"):
    """Violin: an A string note released and left to die away, then the same string
    again; ``blocks`` cycles through the block sizes. Returns (output, idle sample)."""
    from undertone.engine.runtime.engine import Engine
    from undertone.engine.runtime.events import EventBuffer

    eng = Engine(presets.load_instrument("violin"), precision)
    eng.activate(float(ENGINE_RATE), 1024, 1)
    script = {0: ("on", 69), int(0.3 * ENGINE_RATE): ("off", 69),
              int(2.6 * ENGINE_RATE): ("on", 71)}
    total = int(3.0 * ENGINE_RATE)
    out = np.zeros((total, 1), np.float32)
    ev = EventBuffer()
    pos, k, idle_at = 0, 0, None
    while pos < total:
        n = min(blocks[k % len(blocks)], total - pos)
        k += 1
        ev.clear()
        for t, (what, key) in script.items():
            if pos <= t < pos + n:
                ev.note_on(t - pos, key, 0.8) if what == "on" else ev.note_off(t - pos, key)
        eng.process(out[pos:pos + n], ev)
        pos += n
        if idle_at is None and int(0.3 * ENGINE_RATE) < pos < int(2.6 * ENGINE_RATE) \
                and eng.sounding_voices() == 0:
            idle_at = pos
    return out[:, 0], idle_at


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_a_released_string_goes_idle_at_the_same_sample_for_any_block_size(precision):
    """The idle decision is on a fixed grid of samples: before, it was made at the end
    of each call, so a block of 1 stopped a string at its first quiet sample (still
    audible) and the next note on that string started from rest instead of sliding.
    The float32 lanes (difference form, their own denormal floor) too."""
    ref, idle_ref = _engine_in_blocks([1024], precision)
    assert idle_ref is not None, "the released string never went idle: nothing tested"
    for blocks in ([1], [7], [128], [1000, 13, 256]):
        out, idle_at = _engine_in_blocks(blocks, precision)
        assert idle_at is not None, blocks
        assert np.array_equal(out, ref), (blocks, np.flatnonzero(out != ref)[:3])
    tail = ref[int(2.5 * ENGINE_RATE):int(2.6 * ENGINE_RATE)]
    assert np.max(np.abs(tail)) < 1e-5 and np.max(np.abs(ref[-4800:])) > 1e-3
