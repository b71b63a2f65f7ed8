"""``undertone render``: constant bowing or a gesture file, to WAV or FLAC."""

from __future__ import annotations

import math
import os
import sys

from ..engine.runtime import gesture as G
from ..engine.model import params as P
from ..engine.model import presets
from ..engine.model.instrument import PRECISIONS
from ..engine.model.library import find_demo
from ..engine.runtime import render as R
from ..engine.adapters import audiofile
from ..engine.errors import ParameterError

from .progress import ProgressBar
from .report import print_render_report


def register(sub) -> None:
    p = sub.add_parser(
        "render", help="render bowing offline to a WAV/FLAC file",
        description="Render constant bowing (--preset with bow controls) or a gesture "
                    "file (--gesture) offline, through the real-time engine's kernel.")
    p.add_argument("song", nargs="?", metavar="SONG.mid",
                   help="a Standard MIDI File to play through the engine (default preset: "
                        "violin); a shipped demo by its name, e.g. violin-scale.mid "
                        "('undertone presets demos' lists them)")
    p.add_argument("--preset", help="preset name or .toml path (see 'undertone presets')")
    p.add_argument("--gesture", metavar="FILE.toml", help="timed breakpoints for the controls")
    pitch = p.add_mutually_exclusive_group()
    pitch.add_argument("--note", type=float, metavar="MIDI_NUMBER",
                       help="stopped note as a MIDI number (default: the open string)")
    pitch.add_argument("--freq", type=float, metavar="HZ", help="stopped note as a frequency")
    bow = p.add_mutually_exclusive_group()
    bow.add_argument("--force", type=float, metavar="N",
                     help=f"bow force, {P.BY_KEY['bow_force_n'].range_text()}")
    bow.add_argument("--pressing-depth", type=float, metavar="MM",
                     help=f"bow pressing depth (converted through the tension), 0 .. "
                          f"{P.PRESSING_DEPTH_MAX_MM:g} mm")
    p.add_argument("--speed", type=float, metavar="M_PER_S",
                   help=f"bow speed, signed, {P.BY_KEY['bow_speed_mps'].range_text()}")
    p.add_argument("--position", type=float, metavar="BETA",
                   help=f"bow distance from the bridge / open string length, "
                        f"{P.BY_KEY['bow_beta'].range_text()}")
    p.add_argument("--duration", type=float, metavar="S", help="seconds to render (default 2)")
    p.add_argument("--sample-rate", type=float, metavar="HZ", help="default 48000")
    p.add_argument("--output", choices=("body", "bridge"),
                   help="body radiation (default) or the raw bridge force")
    p.add_argument("--gain", type=float, metavar="DB", default=0.0,
                   help=f"output gain, {P.BY_KEY['output_gain_db'].range_text()}")
    p.add_argument("--float32", action="store_true", help="write 32-bit float samples (WAV only)")
    p.add_argument("--bit-depth", choices=("16", "24"), default="24",
                   help="PCM bit depth when not float32 (default 24)")
    p.add_argument("--probe", metavar="FILE.npz",
                   help="save bow velocity, stick/slip state and string shape (a MIDI file: "
                        "every voice's bow velocity, stick state and key)")
    p.add_argument("--probe-rate", type=float, default=4000.0, metavar="HZ",
                   help="string-shape sampling rate of the probe (default 4000)")
    p.add_argument("--block-size", type=int, default=R.DEFAULT_BLOCK, metavar="N",
                   help=f"frames per kernel call (default {R.DEFAULT_BLOCK}); output does not "
                        f"depend on it")
    p.add_argument("--tail", type=float, metavar="S", default=None,
                   help="MIDI: longest ring-out after the song's end (its last event or "
                        "end_of_track, whichever is later; default 5 s); the render stops "
                        "earlier, once the output has stayed below -90 dBFS for 100 ms")
    p.add_argument("--precision", choices=PRECISIONS, default=None,
                   help="MIDI: the engine's modal lanes, float64 or float32 (twice the "
                        "strings per vector; default: the preset's, else float64)")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no report")
    p.add_argument("-o", dest="out", required=True, metavar="OUT.wav",
                   help="output file (.wav or .flac)")
    p.set_defaults(func=run)


def run(args) -> int:
    audiofile.check_output_path(args.out)
    if args.song:
        return _run_midi(args)
    if args.precision is not None:
        raise ParameterError("--precision is for a MIDI file (the engine); constant bowing "
                             "and gestures render through the float64 one-string kernel")
    if args.probe:
        audiofile.check_output_path(args.probe, {".npz": "NPZ"})
    if args.float32 and args.out.lower().endswith(".flac"):
        raise ParameterError("FLAC cannot hold float32 samples; use a .wav output")
    job = _gesture_job(args) if args.gesture else _constant_job(args)
    preset, controls, duration, rate, output, sections = job
    probe = None
    if args.probe:
        if not (10.0 <= args.probe_rate <= rate):
            raise ParameterError(f"--probe-rate {args.probe_rate:g} Hz is out of range; "
                                 f"allowed 10 .. {rate:g} Hz")
        probe = R.ProbeSpec(shape_rate_hz=args.probe_rate)
    bar = ProgressBar("rendering", enabled=not args.quiet and duration >= 3.0)
    try:
        result = R.render(preset, controls, duration, rate, block_size=args.block_size,
                          probe=probe, keep_probe=True, progress=bar.update)
    finally:
        bar.close()
    subtype = "float32" if args.float32 else f"pcm{args.bit_depth}"
    audiofile.write_audio(args.out, result.output(output), rate, subtype)
    if args.probe:
        audiofile.write_probe(args.probe, result.probe_arrays())
    if not args.quiet:
        print_render_report(args.out, result, output, sections, preset, sys.stdout)
    return 0


def _run_midi(args) -> int:
    from ..engine.midi.render import DEFAULT_TAIL_S, render_midi

    if args.gesture:
        raise ParameterError("give a MIDI file or --gesture, not both")
    for flag, value in (("--note", args.note), ("--freq", args.freq), ("--force", args.force),
                        ("--pressing-depth", args.pressing_depth), ("--speed", args.speed),
                        ("--position", args.position), ("--duration", args.duration)):
        if value is not None:
            raise ParameterError(f"{flag} cannot be combined with a MIDI file (the preset and "
                                 f"the file's controllers set it)")
    if args.probe:
        audiofile.check_output_path(args.probe, {".npz": "NPZ"})
    instrument = presets.load_instrument(args.preset or "violin")
    rate = R.check_sample_rate(48000.0 if args.sample_rate is None else args.sample_rate)
    if not (1 <= args.block_size <= 65536):
        raise ParameterError(f"--block-size {args.block_size} is not allowed; use 1 .. 65536")
    bar = ProgressBar("rendering", enabled=not args.quiet)
    try:
        rendered = render_midi(instrument, _shipped(args.song), sample_rate_hz=rate,
                               block_size=args.block_size,
                               tail_s=DEFAULT_TAIL_S if args.tail is None else args.tail,
                               progress=bar.update, probe=bool(args.probe),
                               precision=args.precision)
    finally:
        bar.close()
    audio, probe = rendered if args.probe else (rendered, None)
    subtype = "float32" if args.float32 else f"pcm{args.bit_depth}"
    audiofile.write_audio(args.out, audio[:, 0], rate, subtype)
    if probe is not None:
        audiofile.write_probe(args.probe, probe)
    if not args.quiet:
        peak = float(abs(audio).max()) if audio.size else 0.0
        level = f"{20 * math.log10(peak):.1f} dBFS" if peak > 0 else "silent"
        print(f"wrote {args.out}: {audio.shape[0] / rate:.2f} s at {rate:.0f} Hz, "
              f"{instrument.name}, peak {level}")
    return 0


def _shipped(path: str) -> str:
    """A file the user names; one that is not there but names a shipped demo
    (``violin-scale.mid``, ``demos/alf-slide.toml``) is the demo."""
    if os.path.exists(path):
        return path
    demo = find_demo(path)
    return str(demo) if demo is not None else path


def _constant_job(args):
    if not args.preset:
        raise ParameterError("render needs --preset NAME (constant bowing) or --gesture FILE.toml")
    preset = presets.load(args.preset)
    pitch = 0.0
    if args.note is not None or args.freq is not None:
        pitch = G.pitch_for(preset.string, note=args.note, freq_hz=args.freq)
    if args.pressing_depth is not None:
        _finite("--pressing-depth", args.pressing_depth)
    controls = R.constant_controls(
        preset, force_n=_opt("bow_force_n", args.force, "--force"),
        pressing_depth_mm=args.pressing_depth,
        speed_mps=_opt("bow_speed_mps", args.speed, "--speed"),
        beta=_opt("bow_beta", args.position, "--position"), pitch_semitones=pitch,
        gain_db=_opt("output_gain_db", args.gain, "--gain"))
    duration = R.check_duration(2.0 if args.duration is None else args.duration)
    rate = R.check_sample_rate(48000.0 if args.sample_rate is None else args.sample_rate)
    return preset, controls, duration, rate, args.output or "body", []


def _gesture_job(args):
    for flag, value in (("--note", args.note), ("--freq", args.freq), ("--force", args.force),
                        ("--pressing-depth", args.pressing_depth), ("--speed", args.speed),
                        ("--position", args.position)):
        if value is not None:
            raise ParameterError(f"{flag} cannot be combined with --gesture (the gesture sets it)")
    g = G.load(_shipped(args.gesture))
    name = args.preset or g.preset
    if not name:
        raise ParameterError(f"{args.gesture}: no preset; give --preset NAME or preset = \"...\"")
    preset = presets.load(name)
    rate = R.check_sample_rate(args.sample_rate or g.sample_rate_hz or 48000.0)
    duration = R.check_duration(args.duration if args.duration is not None else g.duration_s)
    controls = G.GestureControls(g, preset.string, rate, preset.bow)
    return preset, controls, duration, rate, args.output or g.output or "body", g.sections


def _opt(key, value, flag):
    if value is None:
        return None
    try:
        return P.param(key).check(value)
    except ParameterError as exc:
        raise ParameterError(f"{flag}: {exc}") from None


def _finite(flag, value):
    if not (0.0 <= value <= P.PRESSING_DEPTH_MAX_MM):
        raise ParameterError(f"{flag} {value:g} mm is out of range; allowed 0 .. "
                             f"{P.PRESSING_DEPTH_MAX_MM:g} mm")
