"""The engine library (``undertone build-engine``, runtime.aot): the same samples as
numba's kernels, a start that never imports numba, and never a library that does not
fit (then numba runs)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from undertone.cli.main import main as cli_main
from undertone.engine.errors import ParameterError
from undertone.engine.kernels import block_layout as EB
from undertone.engine.model import params as P
from undertone.engine.model import presets
from undertone.engine.runtime import aot
from undertone.engine.runtime.engine import Engine
from undertone.engine.runtime.events import EXPR_PRESSURE, EventBuffer

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def library():
    """A library built for this host into a folder of its own (numba compiles the
    kernel object once; the plugin kernel cache keeps it)."""
    old = os.environ.get("UNDERTONE_AOT_DIR")
    folder = tempfile.mkdtemp(prefix="undertone-test-engine-lib-")
    os.environ["UNDERTONE_AOT_DIR"] = folder
    try:
        assert cli_main(["build-engine", "--quiet"]) == 0
        yield Path(folder)
    finally:
        if old is None:
            os.environ.pop("UNDERTONE_AOT_DIR", None)
        else:
            os.environ["UNDERTONE_AOT_DIR"] = old
        shutil.rmtree(folder, ignore_errors=True)


def _play(name, backend, fs, block, channels=2):
    """2.5 s of ``name`` with notes, a chord, a force change, an expression and a
    release, in ``block``-frame blocks (keys from the lowest open string up); the
    output and the backend that ran."""
    eng = Engine(presets.load_instrument(name))
    eng.activate(fs, block, channels, backend=backend)
    k = int(round(eng.vflt[:, EB.VF_OPEN_KEY].min()))
    out = np.zeros((block, channels), dtype=np.float32)
    ev = EventBuffer()
    blocks = int(2.5 * fs) // block
    script = {0: [("on", 0, k, 0.8)], 3: [("on", 7, k + 7, 0.6), ("on", 7, k + 14, 0.5)],
              blocks // 3: [("force", 1, 1.4), ("expr", 2, k + 7, 0.9)],
              blocks // 2: [("off", 0, k), ("off", 4, k + 7)]}
    res = []
    for b in range(blocks):
        ev.clear()
        for item in script.get(b, ()):
            if item[0] == "on":
                ev.note_on(min(item[1], block - 1), item[2], item[3])
            elif item[0] == "off":
                ev.note_off(min(item[1], block - 1), item[2])
            elif item[0] == "force":
                ev.param(min(item[1], block - 1), P.BOW_FORCE, item[2])
            else:
                ev.expression(min(item[1], block - 1), EXPR_PRESSURE, item[3], key=item[2])
        eng.process(out, ev)
        res.append(out.copy())
    return np.concatenate(res), eng.kernels.name


@pytest.mark.parametrize("name, fs, block, channels", [
    ("violin", 48000.0, 128, 2), ("poly-pad", 48000.0, 64, 1), ("violin-e", 96000.0, 256, 2),
    ("kimura-octave", 44100.0, 100, 3)])
def test_the_library_gives_numbas_samples_bit_for_bit(library, name, fs, block, channels):
    # (1 and 3 channels: the library writes 2, the engine one signal to every channel)
    lib, ran_lib = _play(name, "aot", fs, block, channels)
    jit, ran_jit = _play(name, "numba", fs, block, channels)
    assert (ran_lib, ran_jit) == ("aot", "numba")
    assert np.max(np.abs(jit)) > 1e-3                       # it really sounded
    assert np.array_equal(lib, jit), np.max(np.abs(lib - jit))


def test_auto_runs_the_library_and_reset_matches(library):
    eng = Engine(presets.load_instrument("violin"))
    eng.activate(48000.0, 128, 2)
    assert eng.kernels.name == "aot" and eng.lane_width == aot.find(np.float64).width
    ev = EventBuffer()
    ev.note_on(0, 64, 0.8)
    out = np.zeros((128, 2), dtype=np.float32)
    first = []
    for _ in range(2):
        eng.process(out, ev)
        for _ in range(60):
            eng.process(out, None)
        first.append(out.copy())
        eng.reset()                       # silences every voice: the replay is the same
        assert eng.sounding_voices() == 0
    assert np.array_equal(first[0], first[1]) and np.max(np.abs(first[0])) > 1e-3


def test_a_start_with_the_library_never_imports_numba(library):
    script = ("import sys, numpy as np\n"
              "from undertone.engine.model import presets\n"
              "from undertone.engine.runtime.engine import Engine\n"
              "e = Engine(presets.load_instrument('violin'))\n"
              "e.activate(48000, 128, 2)\n"
              "e.process(np.zeros((128, 2), np.float32), None)\n"
              "print(e.kernels.name, 'numba' in sys.modules, 'llvmlite' in sys.modules)\n")
    env = dict(os.environ, UNDERTONE_AOT_DIR=str(library))
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                         text=True, cwd=ROOT, timeout=300)
    assert out.stdout.split() == ["aot", "False", "False"], out.stderr[-500:]


def test_the_library_is_not_used_where_it_cannot_be(library, monkeypatch):
    # float32 lanes run numba
    e32 = Engine(presets.load_instrument("violin"), "float32")
    e32.activate(48000.0, 64, 2)
    assert e32.kernels.name == "numba"
    with pytest.raises(ParameterError, match="no engine library for this host and float32 "
                                             "lanes"):
        Engine(presets.load_instrument("violin"), "float32").activate(48000.0, 64, 2,
                                                                       backend="aot")
    with pytest.raises(ParameterError, match="backend 'gpu' is not allowed; use auto, numba, aot"):
        Engine(presets.load_instrument("violin")).activate(48000.0, 64, 2, backend="gpu")
    # another numba target, or the library switched off: not found
    for var, value in (("NUMBA_CPU_NAME", "haswell"), ("UNDERTONE_AOT", "0")):
        with monkeypatch.context() as m:
            m.setenv(var, value)
            assert aot.find(np.float64) is None
            eng = Engine(presets.load_instrument("violin"))
            eng.activate(48000.0, 64, 2)
            assert eng.kernels.name == "numba"


def test_a_library_that_does_not_fit_is_not_run(library, monkeypatch, tmp_path):
    so, js = aot.paths()
    shutil.copy(so, tmp_path / so.name)
    manifest = json.loads(js.read_text())
    manifest["table"][0][1] = "float32"          # the first array's type: not the engine's
    (tmp_path / js.name).write_text(json.dumps(manifest))
    monkeypatch.setenv("UNDERTONE_AOT_DIR", str(tmp_path))
    eng = Engine(presets.load_instrument("violin"))
    eng.activate(48000.0, 64, 2)
    assert eng.kernels.name == "numba"
    with pytest.raises(ParameterError, match="does not fit this engine's arrays; build it again"):
        Engine(presets.load_instrument("violin")).activate(48000.0, 64, 2, backend="aot")
    # a library without its manifest (a build cut short) is never loaded
    (tmp_path / js.name).unlink()
    assert aot.find(np.float64) is None


def test_the_key_follows_the_sources_and_the_math_flags(monkeypatch, tmp_path):
    base = aot.library_key()
    copy = tmp_path / "engine"
    shutil.copytree(aot.ENGINE_DIR, copy, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(aot, "ENGINE_DIR", copy)
    aot.library_key.cache_clear()
    try:
        assert aot.library_key() == base                    # the same sources: the same key
        kernel = copy / "kernels" / "string_modal.py"
        kernel.write_text(kernel.read_text() + "\n# edited\n")
        aot.library_key.cache_clear()
        edited = aot.library_key()
        monkeypatch.setenv("UNDERTONE_STRICT_MATH", "1")
        aot.library_key.cache_clear()
        strict = aot.library_key()
        assert len({base, edited, strict}) == 3
    finally:
        monkeypatch.undo()
        aot.library_key.cache_clear()


def test_build_engine_says_up_to_date_then_removes(library, capsys):
    assert cli_main(["build-engine"]) == 0
    assert "up to date: " in capsys.readouterr().out
    so, js = aot.paths()
    keep = so.read_bytes(), js.read_text()
    try:
        assert cli_main(["build-engine", "--remove"]) == 0
        assert f"removed {so}" in capsys.readouterr().out
        assert not so.exists() and not js.exists() and aot.find(np.float64) is None
    finally:
        so.write_bytes(keep[0])
        js.write_text(keep[1])


def test_jack_skips_the_extra_compile_only_when_nothing_would_compile(library, monkeypatch):
    # JackStream compiles an inactive engine's kernels before libjack's threads exist
    # (helpers fork only from a one-thread process); with an engine library, which holds
    # the callbacks too, nothing is compiled, so that step is skipped.
    from undertone.engine.adapters import jack_rt

    assert jack_rt.entry_points("float64")["process"].name == "ute_jack_process"
    # the library serves engines of its own lane width only
    from undertone.engine.adapters import callback_entries as CE
    width = aot.find(np.float64).width
    assert CE.entries("float64", width).backend == "aot"
    assert CE.entries("float64", width * 2).backend == "numba"
    eng = Engine(presets.load_instrument("violin"))
    assert jack_rt._starts_warm(eng) is True
    assert jack_rt._starts_warm(Engine(presets.load_instrument("violin"), "float32")) is False
    monkeypatch.setenv("UNDERTONE_AOT", "0")
    assert jack_rt._starts_warm(eng) is False


def test_a_midi_render_with_the_library_never_imports_numba(library, tmp_path):
    # the whole command: parser, MIDI file, translator, engine, WAV writer
    wav = tmp_path / "g.wav"
    script = ("import sys\n"
              "from undertone.cli.main import main\n"
              f"status = main(['render', 'undertone-g.mid', '-o', {str(wav)!r}])\n"
              "print('status', status, 'numba', 'numba' in sys.modules)\n")
    env = dict(os.environ, UNDERTONE_AOT_DIR=str(library))
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                         text=True, cwd=tmp_path, timeout=300)
    assert out.stdout.split()[-4:] == ["status", "0", "numba", "False"], out.stderr[-500:]
    assert wav.stat().st_size > 48000


# --- the real-time callbacks from the library ---------------------------------------------------
def _offline_periods(preset, driver, periods=60, frames=128):
    """``periods`` offline callback periods of ``driver`` ("jack" or "portaudio") through
    the entries the back end in force gives, with notes, a controller, a bend and
    note-offs as MIDI; the output, and the callback's back end."""
    from undertone.engine.adapters import jack_rt as J
    from undertone.engine.adapters import portaudio_rt as PR

    eng = Engine(presets.load_instrument(preset))
    eng.activate(48000.0, frames, 2)
    state = J.CallbackState(eng)
    key = int(round(eng.vflt[:, EB.VF_OPEN_KEY].min()))
    midi = {0: [(5, bytes((0x90, key, 100)))], 3: [(70, bytes((0x90, key + 7, 80)))],
            10: [(0, bytes((0xB0, 1, 90))), (64, bytes((0xE0, 0, 80)))],
            periods // 2: [(17, bytes((0x80, key, 0))), (99, bytes((0x80, key + 7, 0)))]}
    if driver == "portaudio":
        PR.bind_portaudio(state, 2, 48000.0)
        run = lambda msgs: PR.run_offline(state, frames, msgs)          # noqa: E731
    else:
        entry = J.entry_points()["process"]
        run = lambda msgs: state.run_offline(entry, frames, msgs)       # noqa: E731
    out = np.concatenate([run(midi.get(p, [])) for p in range(periods)])
    return out, state.calls.backend


@pytest.mark.parametrize("preset, driver", [("violin", "jack"), ("kimura-octave", "jack"),
                                            ("poly-pad", "portaudio")])
def test_the_library_callbacks_give_numbas_samples_bit_for_bit(library, monkeypatch, preset,
                                                              driver):
    lib, backend = _offline_periods(preset, driver)
    assert backend == "aot"
    monkeypatch.setenv("UNDERTONE_AOT", "0")
    jit, backend = _offline_periods(preset, driver)
    assert backend == "numba"
    assert np.max(np.abs(jit)) > 1e-3                       # the MIDI notes sounded
    assert np.array_equal(lib, jit), np.max(np.abs(lib - jit))


def test_the_library_rings_and_translator_reset_act_as_numbas(library, monkeypatch):
    """The main-thread sides (post ring, MIDI ring, translator reset) leave the same
    arrays whichever back end ran them, including a full ring refusing what does not fit."""
    from undertone.engine.adapters import callback_layout as L
    from undertone.engine.adapters import jack_rt as J

    def run():
        eng = Engine(presets.load_instrument("violin"))
        eng.activate(48000.0, 128, 2)
        st = J.CallbackState(eng)
        rows = np.arange(3 * EB.EV_FIELDS, dtype=np.float64).reshape(3, EB.EV_FIELDS)
        fitted = [st.post_rows(rows) for _ in range(L.POST_RING // 3 + 2)]
        msg = np.array([0x90, 60, 100, 0], dtype=np.uint8)
        pushed = [st.calls.mring_push(st.ctr, st.mring_t, st.mring_b, 1000 + i, msg, 3)
                  for i in range(L.MIDI_RING + 2)]
        entry = J.entry_points()["process"]
        st.run_offline(entry, 128, [(0, bytes((0x90, 64, 90))), (1, bytes((0xE0, 0, 100)))])
        before = st.tstate.copy(), st.tfloat.copy()
        st.calls.reset_translator(st.tstate, st.tfloat)
        return (st.calls.backend, fitted, pushed, st.ctr.copy(), st.post.copy(),
                st.mring_t.copy(), st.mring_b.copy(), before, st.tstate.copy(), st.tfloat.copy())

    lib = run()
    monkeypatch.setenv("UNDERTONE_AOT", "0")
    jit = run()
    assert (lib[0], jit[0]) == ("aot", "numba")
    assert lib[1] == jit[1] and sum(lib[1]) == L.POST_RING       # the ring took what fitted
    assert lib[2] == jit[2] and lib[2] == [L.MR_PUSHED] * L.MIDI_RING + [L.MR_WAIT] * 2
    for a, b in zip(lib[3:7] + lib[8:], jit[3:7] + jit[8:]):
        assert np.array_equal(a, b)
    # what they hold is what was sent, not only the same in both
    _, _, _, ctr, post, mt, mb, before, tstate, tfloat = lib
    rows = np.arange(3 * EB.EV_FIELDS, dtype=np.float64).reshape(3, EB.EV_FIELDS)
    assert np.array_equal(post, np.concatenate([rows] * (L.POST_RING // 3 + 1))[:L.POST_RING])
    assert ctr[L.C_POST_HEAD] == L.POST_RING and ctr[L.C_MR_HEAD] == L.MIDI_RING
    assert np.array_equal(mt[:, L.MR_TIME], 1000 + np.arange(L.MIDI_RING))
    assert np.all(mt[:, L.MR_SIZE] == 3) and np.all(mb[:, :3] == (0x90, 60, 100))
    # the reset is midi_kernel's own, and it really changed the sounding translator
    from undertone.engine.kernels import midi_kernel as MK
    want_t, want_f = before[0].copy(), before[1].copy()
    MK.reset_translator(want_t, want_f)
    want_t[MK.T_DROPPED] = 0
    assert np.array_equal(tstate, want_t) and np.array_equal(tfloat, want_f)
    assert not np.array_equal(before[0], tstate) or not np.array_equal(before[1], tfloat)


@pytest.fixture
def jack_server():
    running = shutil.which("jack_lsp") and subprocess.run(
        ["jack_lsp"], capture_output=True, timeout=10).returncode == 0
    if not running:
        if os.environ.get("UNDERTONE_REQUIRE_JACK") == "1":
            pytest.fail("no JACK server running (scripts/test.sh starts one)")
        pytest.skip("no JACK server running; start one with: jackd -d dummy -r 48000 -p 128")


def test_play_with_the_library_never_imports_numba(library, jack_server, tmp_path):
    # the whole command against the JACK server: parser, preflight, engine, callback
    stats = tmp_path / "stats.json"
    script = ("import json, sys\n"
              "from undertone.cli.main import main\n"
              f"status = main(['play', '--driver', 'jack', '--client-name', 'ut_aot_play', "
              f"'--duration', '0.5', '--stats', {str(stats)!r}])\n"
              "print('status', status, 'numba', 'numba' in sys.modules, 'llvmlite',"
              " 'llvmlite' in sys.modules)\n")
    env = dict(os.environ, UNDERTONE_AOT_DIR=str(library))
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                         text=True, cwd=tmp_path, timeout=120)
    assert out.stdout.split()[-6:] == ["status", "0", "numba", "False", "llvmlite", "False"], \
        out.stderr[-800:]
    assert "build-engine" not in out.stdout           # no tip: the library ran
    data = json.loads(stats.read_text())
    assert (data["callback_backend"], data["engine_backend"]) == ("aot", "aot")
    assert data["stopped_cleanly"] is True
    assert data["callbacks"] > 0.5 * 0.5 * data["sample_rate"] / data["buffer_size"]
