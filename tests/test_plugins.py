"""Issue 13's acceptance with the real core: the plugins ``undertone build-plugin`` builds,
in real hosts, compared sample for sample with the engine.

The bundles are built once for this module by the installed command, the way a user
builds them (``undertone build-plugin --presets violin kimura-octave -o DIR``: the
engine's numba kernels compiled ahead of time, the two presets baked per rate). Then:

* VST3 in pedalboard and DawDreamer (JUCE hosts): an instrument with the parameter
  table of ``undertone.engine.model.params.PARAMS`` (names, ranges, units, the preset's
  values); a MIDI phrase (notes, CC1, CC74, pitch bend) renders the samples
  ``undertone render`` writes for the same MIDI file (within 1e-5; both run the same
  kernels, and the engine is block-size invariant); the kimura-octave preset played
  through the plugin is ALF-2 (its demo's ratio 1 / (2 - beta) of f0, +-3 %, measured as
  tests/test_library.py and tests/test_alf.py measure the engine's); every baked rate
  plays in tune, an unbaked one is silence, not a crash; two instances with different
  presets render as each alone; a saved state loaded into a fresh instance renders the
  same samples (and the engine's samples for those values).
* Sample-accurate automation: a parameter point at offset k inside a block (the
  reference VST3 host of tests/test_vst3.py, driving the interfaces directly: the JUCE
  hosts give every point offset 0) and a patch:Set at frame k (the LV2 ctypes host of
  tests/test_lv2.py) leave the output as without it up to sample k - 1, and the output is
  the Python Engine's with the same parameter event at offset k. Bow speed moves the
  output at exactly k (the rule tests/test_native_core.py measures on Engine); bow force
  acts through the friction, so while the string sticks it shows only at the next slip:
  its output is checked against the Engine with the event at k, and against k - 1 and
  k + 1 (which the plugin must not be).
* LV2 live: jalv runs urn:undertone:violin as a JACK client (dummy server); JACK's
  jack_midiseq plays notes and jack_rec records: every note is at pitch (+-5 cents) and,
  each starting from silence, is the offline Engine's note sample for sample (jack_rec's
  24-bit quantisation); the xruns the server blames on jalv stay within the margin of
  jack_simple_client's run beside it (tests/test_realtime_jack.py's margin).
* State through lilv (the way jalv, Ardour and Carla keep it).
* The static check: the bundles' shared objects need no libpython and reference no
  Py* / numba_* / NRT_* symbol; they export only their format's entry points.
* Bad input to ``undertone build-plugin``: an unknown preset, an unknown format, no
  compiler, a machine without the LV2 headers (a compiler that cannot see them), a
  compile that fails half-way: one line, exit 2, nothing written in the output folder.

Host note (tests/test_vst3.py): these JUCE builds deliver a VST3 parameter's points
(CCs and pitch bend come as IMidiMapping parameters) at the start of their block, so a
render that must match with controllers uses a buffer of 1 sample; notes keep their
offsets at any buffer size.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from console import UNDERTONE
from midi_files import write_midi as _write_midi
from undertone.engine.adapters.plugin import lv2_ttl, vst3_build
from undertone.engine.midi.translator import DEFAULT_MAPPINGS, MidiTranslator
from undertone.engine.model import params as P
from undertone.engine.model import presets as PR
from undertone.engine.runtime.engine import IDLE_WINDOW_S, Engine
from undertone.engine.runtime.events import EventBuffer
from undertone.engine.studies import analysis as A

import test_lv2 as LV2                       # the LV2 ctypes host, lilv, the jalv runner
from test_lv2 import jack_server             # noqa: F401  (the fixture: a JACK server)
from rt_tools.jackd import PERIOD
from test_realtime_jack import XRUN_FLOOR, xrun_margin
from test_vst3 import HOST_C                 # the reference VST3 host's objects

mido = pytest.importorskip("mido")
sf = pytest.importorskip("soundfile")

ROOT = Path(__file__).resolve().parent.parent
PRESETS = ("violin", "kimura-octave")
RATE = 48000
TOL = 1e-5                    # the acceptance: host render vs `undertone render`
PITCH_CENTS = 5.0
RATIO_TOL = 0.03              # tests/test_library.py's RATIO_TOL, tests/test_alf.py's rel
FIGURES: dict[str, object] = {}


def _figure(key, value):
    FIGURES[key] = value
    print(f"\n[plugins] {key}: {value}")


# --- the MIDI phrase: notes, CC1 (bow force), CC74 (bow position), pitch bend ----------
PHRASE = [  # (seconds, mido message); 1 tick = 100 samples at 48 kHz (see write_midi)
    (0.05, dict(type="note_on", note=67, velocity=90)),
    (0.30, dict(type="control_change", control=1, value=100)),
    (0.45, dict(type="control_change", control=74, value=30)),
    (0.60, dict(type="pitchwheel", pitch=2048)),
    (0.80, dict(type="note_on", note=76, velocity=70)),
    (1.00, dict(type="pitchwheel", pitch=0)),
    (1.10, dict(type="note_off", note=67, velocity=0)),
    (1.40, dict(type="note_off", note=76, velocity=0)),
]
PHRASE_S = 1.8
CONTROLLERS_FROM = round(0.30 * RATE)       # the phrase's first controller


def messages(phrase=PHRASE, kinds=None):
    return [mido.Message(time=t, **m) for t, m in phrase if kinds is None or m["type"] in kinds]


def write_midi(path: Path, phrase=PHRASE) -> Path:
    return _write_midi(path, phrase)


def demo_messages(name: str):
    """The preset's [demo] MIDI file as mido messages with absolute times (s)."""
    inst = PR.load_instrument(name)
    t, out = 0.0, []
    for m in mido.MidiFile(str(ROOT / "presets" / inst.demo)):
        t += m.time
        if not m.is_meta:
            out.append(m.copy(time=t))
    return out


def render_cli(tmp: Path, song: str, preset: str) -> np.ndarray:
    """`undertone render SONG --preset P --float32`: the engine's mono output."""
    wav = tmp / f"{preset}.wav"
    r = subprocess.run([UNDERTONE, "render", song, "--preset", preset, "--float32", "--quiet",
                        "-o", str(wav)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    x, fs = sf.read(str(wav), dtype="float32", always_2d=True)
    assert fs == RATE and x.shape[1] == 1
    return x[:, 0]


def engine_render(preset: str, n: int, events=(), *, block=512, params=None) -> np.ndarray:
    """The Python Engine: events [(sample, ("midi", bytes) | ("param", id, value))] through
    the preset's MIDI translator, as the core's; `params` set before activation.
    Returns the left channel (the engine's two channels are the same body output)."""
    inst = PR.load_instrument(preset)
    e = Engine(inst)
    for key, value in (params or {}).items():
        e.set_param(key, value)
    e.activate(float(RATE), block, 2)
    tr = MidiTranslator(inst.midi_map or DEFAULT_MAPPINGS,
                        pitch_bend_range_semitones=inst.pitch_bend_range_semitones,
                        mpe=inst.mpe)
    out = np.zeros((n, 2), dtype=np.float32)
    for s in range(0, n, block):
        m = min(block, n - s)
        ev = EventBuffer()
        for t, item in events:
            if s <= t < s + m:
                if item[0] == "midi":
                    tr.translate(mido.Message.from_bytes(list(item[1])), t - s, ev)
                else:
                    ev.param(t - s, item[1], item[2])
        e.process(out[s:s + m], ev)
    assert np.array_equal(out[:, 0], out[:, 1])
    return out[:, 0]


def max_diff(a, b) -> float:
    return float(np.max(np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64))))


def cents(hz, f0):
    return 1200.0 * np.log2(hz / f0) if np.isfinite(hz) else float("nan")


# --- the build ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("plugins")
    t0 = time.monotonic()
    r = subprocess.run([UNDERTONE, "build-plugin", "--presets", *PRESETS, "-o", str(out)],
                       capture_output=True, text=True, timeout=1200)
    seconds = time.monotonic() - t0
    assert r.returncode == 0, r.stderr
    _figure("build_s", round(seconds, 1))
    vst3 = out / "Undertone.vst3"
    lv2 = out / "undertone.lv2"
    tables = json.loads((lv2 / "tables.json").read_text())
    return {"out": out, "vst3": vst3, "vst3_so": vst3_build.bundle_binary(vst3, "Undertone"),
            "lv2": lv2, "lv2_so": lv2 / "undertone.so", "tables": tables,
            "seconds": seconds, "stdout": r.stdout,
            # the shape tests/test_lv2.py's helpers take
            "bundle": lv2, "so": lv2 / "undertone.so"}


@pytest.fixture(scope="module")
def references(built, tmp_path_factory):
    """`undertone render` of the phrase (violin) and of kimura-octave's demo file."""
    tmp = tmp_path_factory.mktemp("references")
    mid = write_midi(tmp / "phrase.mid")
    return {"mid": mid, "violin": render_cli(tmp, str(mid), "violin"),
            "kimura-octave": render_cli(tmp, Path(PR.load_instrument("kimura-octave").demo).name,
                                        "kimura-octave")}


def test_build_writes_the_two_bundles_and_nothing_else(built):
    assert sorted(p.name for p in built["out"].iterdir()) == ["Undertone.vst3", "undertone.lv2"]
    assert built["vst3_so"].is_file() and built["lv2_so"].is_file()
    for bundle in (built["vst3"], built["lv2"]):
        assert f"wrote {bundle}" in built["stdout"]
    tables = built["tables"]
    assert lv2_ttl.check_tables(tables) == []            # the real core's table is PARAMS
    assert [p["name"] for p in tables["presets"]] == list(PRESETS)
    assert tables["rates"] == [44100, 48000, 88200, 96000, 176400, 192000]
    if shutil.which("lv2ls"):
        r = subprocess.run(["lv2ls"], capture_output=True, text=True, timeout=30,
                           env={**os.environ, "LV2_PATH": str(built["out"])})
        assert sorted(r.stdout.split()) == sorted(f"urn:undertone:{n}" for n in PRESETS)


# --- point 6: the static check ----------------------------------------------------------
@pytest.mark.parametrize("which, exports", [("vst3_so", {"GetPluginFactory", "ModuleEntry",
                                                          "ModuleExit"}),
                                            ("lv2_so", {"lv2_descriptor"})])
def test_shared_objects_need_no_python(built, which, exports):
    so = built[which]
    dyn = subprocess.run(["readelf", "-d", str(so)], capture_output=True, text=True,
                         check=True).stdout
    needed = re.findall(r"\(NEEDED\)\s+Shared library: \[([^\]]+)\]", dyn)
    assert needed and set(needed) <= {"libc.so.6", "libm.so.6"}, needed
    undefined = subprocess.run(["nm", "-D", "--undefined-only", str(so)], capture_output=True,
                               text=True, check=True).stdout.split()
    assert not [s for s in undefined if s.startswith(("Py", "_Py", "numba_", "NRT_"))]
    defined = subprocess.run(["nm", "-D", "--defined-only", str(so)], capture_output=True,
                             text=True, check=True).stdout.split()[2::3]
    assert set(defined) == exports, defined              # the core (ut_*) stays inside
    # the whole symbol table: numba's compiled-in reference counting (NRT_incref/decref)
    # and core.c's NRT_MemInfo_call_dtor are local definitions; nothing of the kind is
    # left for a loader to find, and nothing of CPython's is there at all
    every = [ln.split() for ln in subprocess.run(["nm", "-a", str(so)], capture_output=True,
                                                  text=True, check=True).stdout.splitlines()]
    runtime = [f for f in every if re.match(r"(Py|_Py|NRT_|numba_)", f[-1])]
    assert all(len(f) == 3 and f[1] in "tTrRdDbB" for f in runtime), runtime
    assert not [f for f in runtime if f[-1].startswith(("Py", "_Py"))], runtime


# --- point 1: VST3 in pedalboard --------------------------------------------------------
@pytest.fixture(scope="module")
def pb():
    return pytest.importorskip("pedalboard")


def pb_render(plugin, msgs, seconds, *, rate=RATE, buffer_size=1, reset=True):
    return plugin(msgs, duration=seconds, sample_rate=rate, num_channels=2,
                  buffer_size=buffer_size, reset=reset)


def test_pedalboard_reports_an_instrument_with_the_parameter_table(pb, built):
    plugin = pb.load_plugin(str(built["vst3"]))
    assert plugin.is_instrument and not plugin.is_effect
    by_name = {p.name: (python_name, p) for python_name, p in plugin.parameters.items()}
    violin = Engine(PR.load_instrument("violin"))
    for p in P.PARAMS:
        python_name, param = by_name[p.name]
        assert param.range[0] == pytest.approx(p.min) and param.range[1] == pytest.approx(p.max)
        assert (param.label or "") == p.unit, p.key
        # the value the host shows is the preset's, exactly (not a float's neighbour)
        assert float(getattr(plugin, python_name)) == pytest.approx(violin.param(p.key),
                                                                    rel=1e-6, abs=1e-9), p.key
    assert set(by_name) == {p.name for p in P.PARAMS} | {"Preset"}   # MIDI CC ones hidden
    assert list(by_name["Preset"][1].valid_values) == list(PRESETS)
    assert plugin.preset == "violin"
    plugin.preset = "kimura-octave"
    kimura = Engine(PR.load_instrument("kimura-octave"))
    for p in P.PARAMS:
        assert float(getattr(plugin, by_name[p.name][0])) == pytest.approx(
            kimura.param(p.key), rel=1e-6, abs=1e-9), p.key


def test_pedalboard_renders_what_undertone_render_renders(pb, built, references):
    plugin = pb.load_plugin(str(built["vst3"]))
    out = pb_render(plugin, messages(), PHRASE_S)         # buffer 1: the controllers
    ref = references["violin"]
    assert out.shape == (2, round(PHRASE_S * RATE))
    np.testing.assert_array_equal(out[0], out[1])         # stereo: both channels the body
    n = min(out.shape[1], ref.size)
    assert n == out.shape[1]                               # the render rings out longer
    err = max_diff(out[0, :n], ref[:n])
    _figure("pedalboard_vs_render_max_diff", err)
    assert np.sqrt(np.mean(ref[:n] ** 2)) > 1e-2          # it played
    assert err <= TOL
    # the controllers are in the phrase for real: without them the output is the same up
    # to the first one and differs after it
    notes = pb_render(plugin, messages(kinds=("note_on", "note_off")), PHRASE_S)
    d = np.flatnonzero(notes[0] != out[0])
    assert d.size and d[0] >= CONTROLLERS_FROM
    assert max_diff(notes[0, d[0]:], out[0, d[0]:]) > 1e-2


def test_pedalboard_notes_keep_their_samples_at_any_buffer(pb, built):
    plugin = pb.load_plugin(str(built["vst3"]))
    notes = messages(kinds=("note_on", "note_off"))
    want = pb_render(plugin, notes, PHRASE_S, buffer_size=1)
    for size in (4096, 512, 100):
        np.testing.assert_array_equal(pb_render(plugin, notes, PHRASE_S, buffer_size=size), want)
    events = [(round(m.time * RATE), ("midi", m.bytes())) for m in notes]
    err = max_diff(want[0], engine_render("violin", want.shape[1], events))
    assert err <= TOL, err


def test_kimura_octave_through_the_plugin_is_alf2(pb, built, references):
    """kimura-octave's demo (the open G held 4 s with the preset's heavy slow bow) played
    through the plugin: the samples of `undertone render` of the demo file, and ALF-2 --
    measured as tests/test_library.py measures the demo (the pitch of its [demo] stretch
    over nominal_f0_hz: expect_ratio +-3 %) and as tests/test_alf.py measures the engine
    (the spectrum's lowest line after a second of settling: 1 / (2 - beta) of f0 +-3 %)."""
    inst = PR.load_instrument("kimura-octave")
    plugin = pb.load_plugin(str(built["vst3"]))
    plugin.preset = "kimura-octave"
    msgs = demo_messages("kimura-octave")
    assert [m.type for m in msgs] == ["note_on", "note_off"] and msgs[0].note == 55
    held = msgs[1].time
    out = pb_render(plugin, msgs, held, buffer_size=512)  # notes only: any buffer
    ref = references["kimura-octave"]
    n = min(out.shape[1], ref.size)
    err = max_diff(out[0, :n], ref[:n])
    _figure("kimura_pedalboard_vs_render_max_diff", err)
    assert err <= TOL
    x = out[0].astype(np.float64)
    e = inst.expect
    a, b = (round(e[k] * RATE) for k in ("start_s", "end_s"))
    ratio = A.pitch_hz(x[a:b], RATE) / e["nominal_f0_hz"]
    lines = A.analyze_audio(x[RATE:], RATE, e["nominal_f0_hz"])
    beta = inst.params["bow_beta"]
    _figure("kimura_ratio", {"pitch_over_f0": round(float(ratio), 4),
                             "lowest_line_ratio": round(float(lines["lowest_line_ratio"]), 4),
                             "expect_ratio": e["expect_ratio"], "1/(2-beta)": 1 / (2 - beta)})
    assert ratio == pytest.approx(e["expect_ratio"], rel=RATIO_TOL)
    assert lines["lowest_line_ratio"] == pytest.approx(1.0 / (2.0 - beta), rel=RATIO_TOL)
    assert lines["lowest_strong_line_db"] >= -6.0          # the undertone is a strong line


def test_every_baked_rate_plays_in_tune_and_an_unbaked_one_is_silence(pb, built):
    # pedalboard re-runs its start-up probe after a silent preparation, waiting up to
    # initialization_timeout for sound (10 s by default): keep it short
    plugin = pb.load_plugin(str(built["vst3"]), initialization_timeout=0.5)
    note = [mido.Message("note_on", note=69, velocity=100, time=0.01)]
    first48 = None
    report = {}
    for rate in built["tables"]["rates"]:
        out = pb_render(plugin, note, 0.6, rate=rate, buffer_size=512)
        assert out.shape == (2, round(0.6 * rate))
        assert np.all(np.isfinite(out)) and np.abs(out).max() <= 1.0
        x = out[0].astype(np.float64)
        assert np.sqrt(np.mean(x ** 2)) > 1e-2, rate
        c = cents(A.pitch_hz(x[round(0.3 * rate):], rate, min_period_s=0.8 / 440,
                             max_period_s=1.25 / 440), 440.0)
        report[rate] = round(float(c), 3)
        assert abs(c) <= PITCH_CENTS, (rate, c)
        if rate == RATE:
            first48 = out
    _figure("cents_at_baked_rates", report)
    for rate in (32000, 22050, 50000):                     # not baked: silence, no crash
        out = pb_render(plugin, note, 0.2, rate=rate, buffer_size=512)
        assert out.shape == (2, round(0.2 * rate)) and not np.any(out), rate
    # and the instance is fine afterwards
    np.testing.assert_array_equal(pb_render(plugin, note, 0.6, buffer_size=512), first48)


def test_two_instances_with_different_presets_render_independently(pb, built):
    violin_msgs = messages()
    kimura_msgs = [m for m in demo_messages("kimura-octave") if m.time < 1.0]
    chunks = (0.0, 0.4, 0.7, 1.2)

    def part(msgs, lo, hi):
        return [m.copy(time=m.time - lo) for m in msgs if lo <= m.time < hi]

    def fresh(preset):
        p = pb.load_plugin(str(built["vst3"]))
        p.preset = preset
        return p

    def play(p, msgs, i):
        lo, hi = chunks[i], chunks[i + 1]
        return pb_render(p, part(msgs, lo, hi), hi - lo, buffer_size=256, reset=i == 0)

    alone = {}
    for preset, msgs in (("violin", violin_msgs), ("kimura-octave", kimura_msgs)):
        p = fresh(preset)
        alone[preset] = np.concatenate([play(p, msgs, i) for i in range(3)], axis=1)
    a, b = fresh("violin"), fresh("kimura-octave")
    got = {"violin": [], "kimura-octave": []}
    for i in range(3):                                     # interleaved, one process
        got["kimura-octave"].append(play(b, kimura_msgs, i))
        got["violin"].append(play(a, violin_msgs, i))
    assert a.preset == "violin" and b.preset == "kimura-octave"
    for preset in got:
        np.testing.assert_array_equal(np.concatenate(got[preset], axis=1), alone[preset])
        assert np.sqrt(np.mean(alone[preset] ** 2)) > 1e-2
    assert max_diff(alone["violin"], alone["kimura-octave"]) > 1e-2


# --- point 5: state ---------------------------------------------------------------------
MOVED = {"bow_force_n": 2.5, "bow_speed_mps": 0.125}       # exact as normalised values too


def _state_events(seconds):
    msgs = demo_messages("kimura-octave")[:1]
    return msgs, [(round(m.time * RATE), ("midi", m.bytes())) for m in msgs], \
        round(seconds * RATE)


def test_pedalboard_state_round_trip(pb, built):
    src = pb.load_plugin(str(built["vst3"]))
    src.preset = "kimura-octave"
    names = {p.name: k for k, p in src.parameters.items()}
    for key, value in MOVED.items():
        setattr(src, names[P.BY_KEY[key].name], value)
    state = src.raw_state
    dst = pb.load_plugin(str(built["vst3"]))
    assert dst.preset == "violin"
    dst.raw_state = state
    assert dst.preset == "kimura-octave"
    for key, value in MOVED.items():
        assert float(getattr(dst, names[P.BY_KEY[key].name])) == value
    msgs, events, n = _state_events(1.5)
    got_src = pb_render(src, msgs, 1.5, buffer_size=512)
    got_dst = pb_render(dst, msgs, 1.5, buffer_size=512)
    np.testing.assert_array_equal(got_dst, got_src)
    plain = pb.load_plugin(str(built["vst3"]))
    plain.preset = "kimura-octave"
    assert max_diff(pb_render(plain, msgs, 1.5, buffer_size=512), got_dst) > 1e-3
    err = max_diff(got_dst[0], engine_render("kimura-octave", n, events, params=MOVED))
    _figure("pedalboard_state_vs_engine_max_diff", err)
    assert err <= TOL


@pytest.fixture(scope="module")
def daw():
    return pytest.importorskip("dawdreamer")


def dd_synth(daw, built, block, name):
    engine = daw.RenderEngine(RATE, block)
    synth = engine.make_plugin_processor(name, str(built["vst3"]))
    engine.load_graph([(synth, [])])
    return engine, synth


def test_dawdreamer_parameters_and_the_phrase(daw, built, references):
    engine, synth = dd_synth(daw, built, 1, "dd_phrase")   # block of 1: the controllers
    assert synth.get_num_input_channels() == 0 and synth.get_num_output_channels() == 2
    desc = {d["name"]: d for d in synth.get_parameters_description()}
    for p in P.PARAMS:
        d = desc[p.name]
        assert float(d["min"]) == pytest.approx(p.min) and float(d["max"]) == pytest.approx(p.max)
        assert d["label"] == p.unit and d["isAutomatable"], p.key
    assert desc["Preset"]["isDiscrete"] and desc["Preset"]["text"] == "violin"
    assert synth.load_midi(str(references["mid"]), clear_previous=True, beats=False,
                           all_events=True)
    engine.render(PHRASE_S)
    out = engine.get_audio()
    ref = references["violin"]
    np.testing.assert_array_equal(out[0], out[1])
    n = min(out.shape[1], ref.size)
    assert n >= round(PHRASE_S * RATE) - 1
    err = max_diff(out[0, :n], ref[:n])
    _figure("dawdreamer_vs_render_max_diff", err)
    assert err <= TOL


def test_dawdreamer_state_round_trip(daw, built, tmp_path):
    engine, synth = dd_synth(daw, built, 512, "dd_src")
    index = {d["name"]: d["index"] for d in synth.get_parameters_description()}
    synth.set_parameter(index["Preset"], 1.0)              # the second preset: kimura-octave
    for key, value in MOVED.items():
        p = P.BY_KEY[key]
        synth.set_parameter(index[p.name], (value - p.min) / (p.max - p.min))
    engine.render(0.01)                                    # let the changes reach it
    state = tmp_path / "state.bin"
    synth.save_state(str(state))
    engine2, synth2 = dd_synth(daw, built, 512, "dd_dst")
    try:                                                   # DawDreamer 0.9.0: see test_vst3
        synth2.load_state(str(state))
    except RuntimeError as exc:
        assert str(exc) == "Plugin has no available editor UI."
    assert synth2.get_parameter_text(index["Preset"]) == "kimura-octave"
    _msgs, events, n = _state_events(1.0)
    for s in (synth, synth2):
        s.clear_midi()
        s.add_midi_note(55, 64, 0.0, 2.0)
    engine.render(1.0)
    engine2.render(1.0)
    a, b = engine.get_audio(), engine2.get_audio()
    np.testing.assert_array_equal(b, a)
    err = max_diff(b[0], engine_render("kimura-octave", n, events, params=MOVED)[:b.shape[1]])
    _figure("dawdreamer_state_vs_engine_max_diff", err)
    assert err <= TOL


def test_lv2_state_through_lilv(built, tmp_path):
    """A state saved by lilv from one instance (bow force by patch:Set, so only the
    plugin's state has it; bow speed by its port) restored by lilv into a fresh one: the
    same samples, and the Engine's with those values."""
    tables = built["tables"]
    symbols = [p["key"] for p in tables["params"]]
    LV2._lilv_saved_state(built, tmp_path, dict(MOVED))
    lilv = LV2.Lilv(built["lv2"], LV2.Urids())
    b = lilv.instantiate("urn:undertone:violin", len(symbols))
    b.controls[:] = np.array(tables["presets"][0]["values"], dtype=np.float32)
    assert lilv.restore(b, symbols, tmp_path) == "urn:undertone:violin"
    assert b.controls[symbols.index("bow_speed_mps")] == np.float32(MOVED["bow_speed_mps"])
    b.activate()
    blocks = [b.run(LV2.BLOCK, [(3, "midi", (0x90, 64, 100))] if i == 0 else [])
              for i in range(200)]
    lilv.close(b)
    got = np.concatenate(blocks, axis=1)
    np.testing.assert_array_equal(got[0], got[1])
    want = engine_render("violin", got.shape[1], [(3, ("midi", bytes((0x90, 64, 100))))],
                         block=LV2.BLOCK, params=MOVED)
    err = max_diff(got[0], want)
    _figure("lv2_lilv_state_vs_engine_max_diff", err)
    assert np.sqrt(np.mean(want ** 2)) > 1e-2
    assert err <= TOL
    plain = engine_render("violin", got.shape[1], [(3, ("midi", bytes((0x90, 64, 100))))],
                          block=LV2.BLOCK)
    assert max_diff(plain, want) > 1e-3                    # the state did something


# --- point 3: sample-accurate automation -------------------------------------------------
_CUT = "/* the scenario:"
assert _CUT in HOST_C, "tests/test_vst3.py's HOST_C changed: update the cut"
SCRIPT_HOST_C = HOST_C.split(_CUT)[0] + r"""
/* A scripted run: "new MAXBLOCK" (a fresh instance, 48 kHz, 32-bit), "on OFF KEY VEL",
 * "off OFF KEY VEL", "point ID OFF NORMALISED", "block FRAMES" (process with what was
 * given since the last block, append the stereo frames to the output). */
static void teardown(inst *x)
{
    VT(x->proc, v3_audio_processor_vtbl)->set_processing(x->proc, 0);
    VT(x->comp, v3_component_vtbl)->set_active(x->comp, 0);
    VT(x->comp, v3_component_vtbl)->terminate(x->comp);
    VT(x->mm, v3_midi_mapping_vtbl)->release(x->mm);
    VT(x->ctrl, v3_edit_controller_vtbl)->release(x->ctrl);
    VT(x->proc, v3_audio_processor_vtbl)->release(x->proc);
    VT(x->comp, v3_component_vtbl)->release(x->comp);
}

int main(int argc, char **argv)
{
    if (argc != 4) return 2;
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "%s\n", dlerror()); return 2; }
    _Bool (*entry)(void *) = (_Bool (*)(void *))dlsym(lib, "ModuleEntry");
    void *(*get)(void) = (void *(*)(void))dlsym(lib, "GetPluginFactory");
    if (!entry || !get || !entry(lib)) return 2;
    void *factory = get();
    FILE *sc = fopen(argv[2], "r"), *out = fopen(argv[3], "wb");
    if (!sc || !out) return 2;
    inst x;
    int have = 0;
    struct evlist e = evs();
    struct changes c = chs();
    char cmd[16];
    while (fscanf(sc, "%15s", cmd) == 1) {
        int a = 0, b = 0;
        unsigned id = 0;
        double v = 0.0;
        if (!strcmp(cmd, "new") && fscanf(sc, "%d", &a) == 1) {
            if (have) teardown(&x);
            x = make(factory);
            start(&x, V3_SAMPLE32, a);
            have = 1;
        } else if (!strcmp(cmd, "on") && fscanf(sc, "%d %d %lf", &a, &b, &v) == 3) {
            note(&e, V3_EVENT_NOTE_ON, a, b, (float)v);
        } else if (!strcmp(cmd, "off") && fscanf(sc, "%d %d %lf", &a, &b, &v) == 3) {
            note(&e, V3_EVENT_NOTE_OFF, a, b, (float)v);
        } else if (!strcmp(cmd, "point") && fscanf(sc, "%u %d %lf", &id, &a, &v) == 3) {
            point(&c, id, a, v);
        } else if (!strcmp(cmd, "block") && fscanf(sc, "%d", &a) == 1 && have) {
            block(&x, a, 0, &e, &c, out);
            e = evs();
            c = chs();
        } else {
            fprintf(stderr, "bad script at %s\n", cmd);
            return 3;
        }
    }
    if (have) teardown(&x);
    fclose(out);
    void (*exitf)(void) = (void (*)(void))dlsym(lib, "ModuleExit");
    if (exitf) exitf();
    return 0;
}
"""

KS = (0, 37, 200, 511)                    # offsets inside the 512-frame block
AUTO_BLOCK = 512
CHANGE_BLOCK, AUTO_BLOCKS = 11, 14        # a note held 11 blocks, the change, 2 blocks more
NOTE_VELOCITY = 89                        # MIDI; the VST3 host sends 89 / 127
# (parameter, plain value): values whose normalised form is exact in binary, so the
# host's number is the engine's
AUTOMATED = {"speed": (P.BOW_SPEED, 0.375), "force": (P.BOW_FORCE, 0.9375)}


def _norm(pid, value):
    p = P.PARAMS[pid]
    v = (value - p.min) / (p.max - p.min)
    assert p.min + v * (p.max - p.min) == value
    return v


def _auto_events(pid=None, value=None, k=None):
    ev = [(0, ("midi", bytes((0x90, 64, NOTE_VELOCITY))))]
    if pid is not None:
        ev.append((CHANGE_BLOCK * AUTO_BLOCK + k, ("param", pid, value)))
    return ev


@pytest.fixture(scope="module")
def vst3_host(built, tmp_path_factory):
    """Run the reference host over a script of runs; return a list of (n,) outputs."""
    work = tmp_path_factory.mktemp("vst3_host")
    src = work / "host.c"
    src.write_text(SCRIPT_HOST_C)
    exe = work / "host"
    subprocess.run([vst3_build.find_compiler(), "-std=c11", "-O1", "-Wall", "-Wno-unused",
                    f"-I{vst3_build.HERE}", str(src), "-o", str(exe), "-ldl"], check=True)

    def run(runs):
        lines, lengths = [], []
        for blocks in runs:
            lines.append(f"new {AUTO_BLOCK}")
            for frames, items in blocks:
                lines.extend(items)
                lines.append(f"block {frames}")
            lengths.append(sum(f for f, _ in blocks))
        script, audio = work / "script.txt", work / "audio.f32"
        script.write_text("\n".join(lines) + "\n")
        r = subprocess.run([str(exe), str(built["vst3_so"]), str(script), str(audio)],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        frames = np.fromfile(audio, dtype=np.float32).reshape(-1, 2)
        assert len(frames) == sum(lengths)
        outs, pos = [], 0
        for n in lengths:
            np.testing.assert_array_equal(frames[pos:pos + n, 0], frames[pos:pos + n, 1])
            outs.append(frames[pos:pos + n, 0])
            pos += n
        return outs
    return run


def _vst3_run(pid=None, value=None, k=None):
    blocks = []
    for b in range(AUTO_BLOCKS):
        items = [f"on 0 64 {NOTE_VELOCITY / 127!r}"] if b == 0 else []
        if b == CHANGE_BLOCK and pid is not None:
            items.append(f"point {pid} {k} {_norm(pid, value)!r}")
        blocks.append((AUTO_BLOCK, items))
    return blocks


def _check_sample_accurate(label, base, moved, want, engine_near, k, what):
    """moved (the plugin with the change at k of block CHANGE_BLOCK) vs base (without it),
    want (Engine, the same event at k) and engine_near (Engine, the event at k -+ 1)."""
    at = CHANGE_BLOCK * AUTO_BLOCK
    err = max_diff(moved, want)
    assert err <= TOL, (label, k, err)
    np.testing.assert_array_equal(moved[:at + k], base[:at + k])    # nothing before k
    d = np.flatnonzero(moved != base)
    assert d.size, (label, k, "the change did nothing")
    first = int(d[0]) - at
    e = np.flatnonzero(want != engine_render_base(what))
    assert first == int(e[0]) - at, (label, k)                     # where the Engine moves
    if what == "speed":
        assert first == k, (label, k, first)                       # exactly at k
    else:
        assert first >= k, (label, k, first)
    for near in engine_near:                                        # not k - 1, not k + 1
        assert max_diff(moved, near) > 0.0, (label, k)
    return err, first


_BASE = {}


def engine_render_base(_what=None):
    if "base" not in _BASE:
        _BASE["base"] = engine_render("violin", AUTO_BLOCKS * AUTO_BLOCK, _auto_events(),
                                      block=AUTO_BLOCK)
    return _BASE["base"]


def _engine_auto(pid, value, k):
    return engine_render("violin", AUTO_BLOCKS * AUTO_BLOCK, _auto_events(pid, value, k),
                         block=AUTO_BLOCK)


@pytest.mark.parametrize("what", list(AUTOMATED))
def test_vst3_parameter_point_inside_a_block_is_sample_accurate(vst3_host, what):
    pid, value = AUTOMATED[what]
    runs = [_vst3_run()] + [_vst3_run(pid, value, k) for k in KS]
    base, *moved = vst3_host(runs)
    np.testing.assert_array_equal(base, engine_render_base())
    report = {}
    for k, out in zip(KS, moved):
        near = [_engine_auto(pid, value, j) for j in (k - 1, k + 1) if 0 <= j < AUTO_BLOCK]
        report[k] = _check_sample_accurate("vst3", base, out, _engine_auto(pid, value, k), near,
                                           k, what)
    _figure(f"vst3_{what}_point: k -> (max diff vs Engine, first changed sample - block start)",
            report)


@pytest.mark.parametrize("what", list(AUTOMATED))
def test_lv2_patch_set_is_sample_accurate(built, what):
    pid, value = AUTOMATED[what]
    key = P.PARAMS[pid].key
    lib = LV2.Lib(built["lv2_so"])
    tables = built["tables"]

    def run(k=None):
        plugin = lib.instantiate("urn:undertone:violin", len(tables["params"]),
                                 max_block=AUTO_BLOCK)
        assert plugin is not None
        plugin.controls[:] = np.array(tables["presets"][0]["values"], dtype=np.float32)
        plugin.activate()
        outs = []
        for b in range(AUTO_BLOCKS):
            ev = [(0, "midi", (0x90, 64, NOTE_VELOCITY))] if b == 0 else []
            if b == CHANGE_BLOCK and k is not None:
                ev.append((k, "set", (key, value, "Double")))
            outs.append(plugin.run(AUTO_BLOCK, ev))
        plugin.close()
        out = np.concatenate(outs, axis=1)
        np.testing.assert_array_equal(out[0], out[1])
        return out[0]

    base = run()
    np.testing.assert_array_equal(base, engine_render_base())      # the ports: no change
    report = {}
    for k in KS:
        near = [_engine_auto(pid, value, j) for j in (k - 1, k + 1) if 0 <= j < AUTO_BLOCK]
        report[k] = _check_sample_accurate("lv2", base, run(k), _engine_auto(pid, value, k),
                                           near, k, what)
    _figure(f"lv2_{what}_patch_set: k -> (max diff vs Engine, first changed sample - block "
            f"start)", report)


# --- point 2: LV2 live, jalv under JACK ---------------------------------------------------
LIVE_S = 20.0
LIVE_LOOP = 360000                          # 7.5 s: each note starts from silence
LIVE_NOTES = ((0, 57, 36000), (168000, 76, 36000))   # (start, key, length) in the loop
LIVE_VELOCITY = 64                          # jack_midiseq's
SETTLE_S = 0.15                             # pitch measured past the attack ...
LSB24 = 2.0 ** -23                          # jack_rec -b 24
SHIFT_PERIODS = 8                           # periods one xrun may move the recording by


@pytest.mark.live
def test_jalv_live_plays_the_engines_notes_at_pitch(built, jack_server, tmp_path, monkeypatch):
    """jalv runs urn:undertone:violin under JACK; jack_midiseq loops A3 and E5 (0.75 s
    each, far enough apart that each starts from silence), jack_rec records 20 s beside
    jack_simple_client. Each recorded note: at pitch (+-5 cents, its held part after the
    attack) and the offline Engine's note (velocity 64, the same length, the same place on
    the engine's idle grid) sample for sample up to jack_rec's 24-bit quantisation, from
    its first sample to its tail's exact silence; xruns blamed on jalv within the JACK
    margin."""
    monkeypatch.setattr(LV2, "LOOP", LIVE_LOOP)
    monkeypatch.setattr(LV2, "LIVE_NOTES", LIVE_NOTES)
    audio, fs, xruns, wall = LV2._live(built, tmp_path, LIVE_S, ["urn:undertone:violin"],
                                       reference=True, server=jack_server)
    assert fs == RATE
    # an xrun anywhere in the graph (a late cycle of the shared machine under the dummy
    # driver) drops or repeats a period of the recording, and spoils the note it falls in
    # (at most one note per xrun counted) -- or lets jack_rec copy jalv's two outputs while
    # jalv still writes them: a period whose channels differ counts as one of those
    spoiled = 1 if xruns is None else \
        xruns["ours"] + xruns["c_client"] + (xruns.get("driver") or 0)
    n = audio.shape[0] // PERIOD * PERIOD
    torn = np.flatnonzero((audio[:n, 0] != audio[:n, 1]).reshape(-1, PERIOD).any(axis=1))
    assert torn.size <= spoiled, (torn, xruns)
    x = audio[:, 0].astype(np.float64)
    nz = np.flatnonzero(x)
    assert nz.size, "the recording is silent"
    gap = int(0.05 * fs)
    onsets = ([int(nz[0])] if nz[0] >= gap else []) + \
        [int(nz[i + 1]) for i in np.flatnonzero(np.diff(nz) > gap)]
    length = LIVE_NOTES[0][2]
    stretches = [(o, onsets[i + 1] if i + 1 < len(onsets) else len(x))
                 for i, o in enumerate(onsets)]
    stretches = [(o, e) for o, e in stretches if e - o >= length]   # not cut by the end
    assert stretches, onsets
    # A released voice goes idle (exact silence) at a point of the engine's idle grid,
    # every IDLE_WINDOW_S counted from activation (engine_block.idle_died_away): where a
    # note's tail ends depends on where it started on that grid. The grid of jalv's
    # instance is found from the first note's last sample; every note is then rendered
    # offline from the same place on the grid and compared, its tail's end included.
    window = round(IDLE_WINDOW_S * fs)
    o0, e0 = stretches[0]
    grid = o0 + int(np.flatnonzero(x[o0:e0])[-1]) + 1
    assert e0 - grid > gap, "the first note did not die away before the next"
    notes = []
    shifts = []                     # each exact note's grid shift (periods), in time order
    for o, end in stretches:
        held = x[o + int(SETTLE_S * fs): o + length]
        c = {key: cents(A.pitch_hz(held, fs, min_period_s=0.8 / f0, max_period_s=1.25 / f0),
                        f0)
             for _, key, _ in LIVE_NOTES for f0 in [440.0 * 2 ** ((key - 69) / 12)]}
        key = min(c, key=lambda k: abs(c[k]) if np.isfinite(c[k]) else np.inf)
        seg = x[o:end]
        # An xrun drops or repeats periods of the recording against jalv's engine clock,
        # and so moves the idle grid of every later note by a whole number of periods: in
        # CI runs of 2026-12-17 and 12-18, 2 xruns moved it by 2 and by 4 periods (the
        # onsets 512 samples closer than the loop's), and 4 xruns in a run here by 17
        # periods (every note still exact on it). With no xrun the grid is the first
        # note's. After one, a note's own tail end names the shift, which must be a whole
        # number of periods (at most SHIFT_PERIODS per xrun); without a tail on such a
        # shift, the shifts up to one period per xrun are tried. The note is exact only if
        # it is then the Engine's sample for sample, its tail's end included, and the
        # shift may change from note to note only as often as there were xruns.
        tail = o + int(np.flatnonzero(seg)[-1]) + 1
        most = SHIFT_PERIODS * min(spoiled, 4)      # < half of 75, the periods' own cycle
        named = [k for k in range(-most, most + 1) if (tail - grid - k * PERIOD) % window == 0]
        tried = []
        for k in named or sorted(range(-min(spoiled, 4), min(spoiled, 4) + 1), key=abs):
            phase = (o - grid - k * PERIOD) % window
            ref = engine_render("violin", phase + seg.size,
                                [(phase, ("midi", bytes((0x90, key, LIVE_VELOCITY)))),
                                 (phase + length, ("midi", bytes((0x80, key, 0))))])
            assert not ref[:phase].any()
            tried.append((max_diff(seg, ref[phase:]) / LSB24, k))
            if tried[-1][0] <= 2.0:
                break
        diff, k = min(tried)
        notes.append((o / fs, key, c[key], diff))
        shifts.append(k if diff <= 2.0 else None)
    keys = sorted({k for _, k, _, _ in notes})
    shown = [(round(t, 3), k, round(float(c), 3), round(d, 2)) for t, k, c, d in notes]
    print(f"\n[plugins] jalv live {LIVE_S:.0f} s ({wall:.1f} s wall): notes (s, key, cents, "
          f"max |live - Engine| in 24-bit LSB) {shown}; grid shifts (periods) {shifts}; "
          f"xruns {xruns}")
    FIGURES["jalv_live"] = {"notes": notes, "xruns": xruns, "grid_shifts": shifts}
    assert len(notes) >= 2 * LIVE_S / (LIVE_LOOP / fs) - 2, notes
    assert keys == sorted(k for _, k, _ in LIVE_NOTES)
    assert all(abs(c) <= PITCH_CENTS for _, _, c, _ in notes), notes
    # every note the Engine's, sample for sample, but for the notes xruns spoiled
    exact = sum(d <= 2.0 for _, _, _, d in notes)
    FIGURES["jalv_live"]["exact_notes"] = f"{exact} of {len(notes)}"
    assert exact >= len(notes) - spoiled, (notes, xruns)
    moved = [k for k in shifts if k is not None]
    assert sum(a != b for a, b in zip([0] + moved, moved)) <= spoiled, (shifts, xruns)
    if xruns is None:
        pytest.skip("per-client xruns unavailable (server log not readable)")
    allowed = max(xruns["c_client"], XRUN_FLOOR) + xrun_margin(xruns["c_client"])
    assert xruns["ours"] <= allowed, (allowed, xruns)


# --- point 7: bad input to the build ------------------------------------------------------
def _build_fails(out: Path, *args, env=None):
    """Run build-plugin expecting failure: one line on stderr, exit 2, `out` untouched."""
    before = sorted(p.name for p in out.iterdir()) if out.exists() else None
    r = subprocess.run([UNDERTONE, "build-plugin", *args, "-o", str(out)], capture_output=True,
                       text=True, timeout=600, env={**os.environ, **(env or {})})
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("undertone build-plugin: error: "), r.stderr
    after = sorted(p.name for p in out.iterdir()) if out.exists() else None
    assert after == before, after
    return lines[0]


def test_unknown_preset_and_format_are_one_line(tmp_path):
    msg = _build_fails(tmp_path / "new", "--presets", "violin", "no-such-preset")
    assert "'no-such-preset'" in msg and "violin" in msg
    msg = _build_fails(tmp_path / "new", "--format", "vst3,au", "--presets", "violin")
    assert "unknown format au" in msg
    (tmp_path / "kept").mkdir()
    (tmp_path / "kept" / "mine.txt").write_text("a user's file\n")
    _build_fails(tmp_path / "kept", "--presets", "nope")


def test_no_compiler_is_one_line(tmp_path):
    msg = _build_fails(tmp_path / "out", "--presets", "violin", env={"CC": "/nonexistent/cc"})
    assert "no C compiler" in msg


def _compiler_without_lv2_headers(tmp: Path) -> Path:
    """A real C compiler on a machine without lv2-dev: the system include folders as seen
    through link farms that leave out lv2*, and nothing else changed."""
    cc = vst3_build.find_compiler()
    probe = subprocess.run([cc, "-v", "-E", "-x", "c", os.devnull], capture_output=True,
                           text=True).stderr
    dirs = probe.split("#include <...> search starts here:")[1].split("End of search list.")[0]
    flags = []
    for i, d in enumerate(dirs.split()):
        d = Path(d)
        if not d.is_dir():
            continue
        if not any(p.name.startswith("lv2") for p in d.iterdir()):
            flags += ["-isystem", str(d)]
            continue
        farm = tmp / f"include{i}"
        farm.mkdir()
        for p in d.iterdir():
            if not p.name.startswith("lv2"):
                (farm / p.name).symlink_to(p)
        flags += ["-isystem", str(farm)]
    wrapper = tmp / "cc-without-lv2"
    wrapper.write_text(f"#!/bin/sh\nexec {cc} -nostdinc {' '.join(flags)} \"$@\"\n")
    wrapper.chmod(0o755)
    ok, lv2 = tmp / "ok.c", tmp / "lv2.c"
    ok.write_text("#include <stdio.h>\n#include <math.h>\nint main(void) { return 0; }\n")
    lv2.write_text("#include <lv2/core/lv2.h>\nint main(void) { return 0; }\n")
    assert subprocess.run([str(wrapper), str(ok), "-o", str(tmp / "ok"), "-lm"]).returncode == 0
    assert subprocess.run([str(wrapper), "-fsyntax-only", str(lv2)],
                          capture_output=True).returncode != 0
    return wrapper


def test_a_machine_without_lv2_headers_cannot_build_lv2(tmp_path):
    if not Path("/usr/include/lv2").exists():
        pytest.skip("the LV2 headers are not where this test hides them from")
    cc = _compiler_without_lv2_headers(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    msg = _build_fails(out, "--presets", "violin", env={"CC": str(cc)})      # default: both
    assert "--format lv2 cannot be built here" in msg and "lv2-dev" in msg
    # the same machine builds the VST3 alone
    r = subprocess.run([UNDERTONE, "build-plugin", "--format", "vst3", "--presets", "violin",
                        "--quiet", "-o", str(out)], capture_output=True, text=True, timeout=900,
                       env={**os.environ, "CC": str(cc)})
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in out.iterdir()) == ["Undertone.vst3"]


def test_a_compile_failing_half_way_leaves_nothing(tmp_path):
    """The core and the VST3 build, then the LV2 shell fails to compile: one line, exit 2,
    and neither the finished VST3 nor any temporary folder is left in the output."""
    cc = vst3_build.find_compiler()
    wrapper = tmp_path / "cc-failing-on-lv2c"
    wrapper.write_text("#!/bin/sh\nfor a in \"$@\"; do case \"$a\" in */lv2.c) "
                       "echo 'lv2.c:1:1: error: simulated failure' >&2; exit 1;; esac; done\n"
                       f"exec {cc} \"$@\"\n")
    wrapper.chmod(0o755)
    out = tmp_path / "out"
    out.mkdir()
    (out / "mine.txt").write_text("a user's file\n")
    msg = _build_fails(out, "--presets", "violin", env={"CC": str(wrapper)})
    assert "simulated failure" in msg


def test_report_figures():
    """The figures of this module, printed for the record."""
    print("\n[plugins] " + json.dumps({k: v for k, v in FIGURES.items() if k != "jalv_live"},
                                      default=str))
