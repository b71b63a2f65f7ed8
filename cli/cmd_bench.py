"""``undertone bench``: how fast the engine runs on this machine, and how many voices fit."""

from __future__ import annotations

import datetime
import json
import os
import platform
import subprocess

from ..engine.model import presets
from ..engine.adapters.audiofile import atomic_path, check_output_path
from ..engine.model.string import OVERSAMPLE_PERIOD

INSTRUMENTS = ("violin", "viola", "cello", "double-bass")
RATES = (44100.0, 48000.0, 96000.0)
SWEEP_BLOCKS = (16, 32, 64, 128, 256, 512, 1024, 2048)
SWEEP_VOICES = (1, 8, 32)
CEILING_BLOCKS = (64, 128, 256)
ISSUE11_CEILING_PRESET = "violin"     # poly copies of its G string: player bowing, the ear


class _Benchmark:
    """``engine.studies.benchmark``, imported on first use: it loads numba, and every
    command's parser imports this module (the others start without numba)."""

    def __getattr__(self, name):
        from ..engine.studies import benchmark

        return getattr(benchmark, name)


B = _Benchmark()


def register(sub) -> None:
    p = sub.add_parser("bench", help="measure per-voice cost, block times, polyphony, start-up")
    p.add_argument("--quick", action="store_true",
                   help="one voice, the 128-frame polyphony ceiling, the C reference, the "
                        "host's and the AVX2 build with float64 and float32 lanes, warm and "
                        "cold start (about 100 s on a 2-core VM)")
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    p.add_argument("--markdown", metavar="FILE", help="also write the figures as markdown")
    p.set_defaults(func=run)


def _warm_aot() -> dict:
    """The warm start through the engine library (built first if missing), or why not."""
    from ..engine.errors import UndertoneError

    try:
        return B.start_up_s(repeats=3, aot=True)
    except (UndertoneError, RuntimeError, OSError) as exc:
        return {"error": str(exc).splitlines()[0][:200]}


def _play_start(aot: bool, repeats: int) -> dict:
    """``undertone play``'s start (a private JACK server), or why it was not measured."""
    from ..engine.errors import UndertoneError
    from ..engine.studies import play_start

    try:
        return play_start.play_start_s(repeats=repeats, aot=aot)
    except (UndertoneError, RuntimeError, OSError, subprocess.SubprocessError) as exc:
        return {"error": str(exc).splitlines()[0][:200]}


def run(args) -> int:
    for path, kinds in ((args.json, {".json": "JSON"}), (args.markdown, {".md": "MD"})):
        if path:
            check_output_path(path, kinds)
    report = {"machine": _machine(), "quick": bool(args.quick)}
    report["per_voice"] = _per_voice(args.quick)
    report["issue11_voices"] = _issue11_voices(args.quick)
    if not args.quick:
        report["block_sweep"] = _sweep()
    report["ceilings"] = _ceilings((128,) if args.quick else CEILING_BLOCKS, args.quick)
    report["c_reference"] = _c_reference(report["ceilings"])
    report["builds"] = _builds(report, args.quick)
    if not args.quick:
        report["plugin_core"] = _plugin_core()
    report["warm_start"] = B.start_up_s(repeats=3)
    _say(f"warm start  {_start_text(report['warm_start'])} to the first block (numba's cache)")
    report["warm_start_aot"] = _warm_aot()
    if "error" in report["warm_start_aot"]:
        _say(f"warm start  engine library: not measured ({report['warm_start_aot']['error']})")
    else:
        _say(f"warm start  {_start_text(report['warm_start_aot'])} to the first block (engine "
             f"library, {_built_text(report['warm_start_aot'])})")
    for key, aot in (("play_start_aot", True), ("play_start", False)):
        report[key] = _play_start(aot, 3 if args.quick else 5)
        label = "engine library" if aot else "numba's cache"
        if "error" in report[key]:
            _say(f"play start  {label}: not measured ({report[key]['error']})")
        else:
            _say(f"play start  {_start_text(report[key])} from launch to JACK running the "
                 f"callback ({label}; callback/block back ends {report[key]['backend']})")
    report["parallel"] = B.parallel_cores()
    _say(f"parallel    two busy processes got {report['parallel']['cores']:.2f} cores' worth "
         f"(one alone {report['parallel']['solo_s']:.2f} s, two at once "
         f"{report['parallel']['together_s']:.2f} s each)")
    report["cold_start"] = B.start_up_s(repeats=1 if args.quick else 3, cold=True)
    _say(f"cold start  {_start_text(report['cold_start'])} (empty numba cache, compile helpers)")
    if not args.quick:
        report["cold_start_serial"] = B.start_up_s(repeats=2, cold=True, helpers=False)
        _say(f"cold start  {_start_text(report['cold_start_serial'])} (empty numba cache, "
             f"helpers off)")
        report["memory"] = [B.memory_bytes(_engine(name)) for name in INSTRUMENTS]
        for m in report["memory"]:
            _say(f"memory      {m['instrument']:<12} {m['bytes'] / 1024:8.1f} KiB, "
                 f"{m['bytes_per_voice'] / 1024:6.1f} KiB per voice")
    if args.json:
        _write(args.json, json.dumps(report, indent=2))
    if args.markdown:
        _write(args.markdown, markdown(report))
    return 0


def _start_text(s: dict) -> str:
    if s["repeats"] == 1:
        return f"{s['seconds']:.2f} s (1 run)"
    return f"{s['seconds']:.2f} s (median of {s['repeats']}, {s['min']:.2f}-{s['max']:.2f} s)"


def _built_text(s: dict) -> str:
    return f"built in {s['build_s']:.1f} s" if s.get("built_now") else "built before this run"


def _say(text: str) -> None:
    print(text, flush=True)


def _engine(name):
    from ..engine.runtime.engine import Engine

    e = Engine(presets.load_instrument(name))
    e.activate(48000.0, 128, 2)
    return e


def _per_voice(quick: bool) -> list:
    rows = []
    if quick:
        cases = [(presets.load("violin-g"), 48000.0)]
    else:
        cases = [(pre, rate) for name in INSTRUMENTS
                 for pre in presets.load_instrument(name).strings for rate in RATES]
    # A second of untimed work first: on this VM the first seconds after idle run
    # up to 1.5x slower (the first three rows of a run read 138-144 ns where the
    # same string measured 85-94 ns elsewhere in it).
    B.per_voice_cost(cases[0][0], cases[0][1], seconds=1.0, repeats=1)
    for pre, rate in cases:
        r = B.per_voice_cost(pre, rate, seconds=0.5 if quick else 1.0, repeats=3 if quick else 5)
        rows.append(r)
        _say(f"voice       {r['preset']:<18} {rate / 1000:5.1f} kHz {r['modes']:4d} modes "
             f"{r['ns_per_sample']:7.1f} ns/sample (min {r['ns_per_sample_min']:.1f}, max "
             f"{r['ns_per_sample_max']:.1f})  x{r['real_time_factor']:.0f} real time, "
             f"{_percent(r['fraction_of_peak'])} of peak")
    return rows


def _issue11_voices(quick: bool) -> dict:
    """Issue 11's cost figures: the violin at its defaults (player bowing, the ear) through
    the engine, and the single-string renderer (a short note at twice the rate)."""
    seconds, repeats = (1.0, 3) if quick else (2.0, 5)
    engine_rows, render_rows = [], []
    for instrument, key, label in B.ISSUE11_ENGINE_NOTES:
        r = dict(B.engine_voice_cost(instrument, key, B.RATE, seconds=seconds, repeats=repeats),
                 label=label)
        engine_rows.append(r)
        _say(f"issue 11    engine {instrument} {label:<10} (key {key}, {r['string']} string "
             f"+{r['pitch_semitones']:.0f} st) {r['modes']:4d} modes {r['ns_per_sample']:7.1f} "
             f"ns/sample (min {r['ns_per_sample_min']:.1f}, max {r['ns_per_sample_max']:.1f}; "
             f"no note {r['idle_ns_per_sample']:.1f})  {r['bowing']} bowing, ear "
             f"{'on' if r['intonation'] >= 0.5 else 'off'}")
    for preset, pitch, label in B.ISSUE11_RENDER_NOTES:
        r = dict(B.per_voice_cost(preset, B.RATE, seconds=seconds, repeats=repeats,
                                  pitch_semitones=pitch), label=label)
        render_rows.append(r)
        _say(f"issue 11    render {preset:<10} {label:<10} (+{pitch:.0f} st, {r['oversample']}x "
             f"rate) {r['modes']:4d} modes {r['ns_per_sample']:7.1f} ns/sample (min "
             f"{r['ns_per_sample_min']:.1f}, max {r['ns_per_sample_max']:.1f})")
    result = {"sample_rate_hz": B.RATE, "block": B.BLOCK, "engine": engine_rows,
              "render": render_rows}
    if not quick:       # the bench's own ceiling (violin-g) has fixed bowing and no ear
        result["ceiling"] = dict(_ceiling(B.BLOCK, quick, preset=ISSUE11_CEILING_PRESET),
                                 bowing=_bowing_text(ISSUE11_CEILING_PRESET))
    return result


def _bowing_text(name: str) -> str:
    """How a preset's engine bows at its defaults, e.g. "player bowing, ear on"."""
    from ..engine.model import params as P

    inst = presets.load_instrument(name)
    ear = inst.params.get("intonation", P.param("intonation").default)
    return f"{inst.bowing} bowing, ear {'on' if ear >= 0.5 else 'off'}"


def _sweep() -> list:
    rows = []
    for voices in SWEEP_VOICES:
        for block in SWEEP_BLOCKS:
            r = B.block_times(voices, block, seconds=1.0)
            rows.append(r)
            _say(f"block       {voices:3d} voices {block:5d} frames: p50 {r['p50_us']:8.1f} us, "
                 f"p99 {r['p99_us']:8.1f} us, max {r['max_us']:8.1f} us of "
                 f"{r['period_us']:8.1f} us ({100 * r['p99_fraction']:.0f}% at p99)")
    return rows


def _c_reference(ceilings) -> dict:
    """Issue 14: a C finite-difference kernel of the reference's class, built
    (cc -O3 -march=native) and timed in this run, and the 128-frame ceiling over the
    C-reference voices: the figure that compares across machines."""
    from ..engine.errors import UndertoneError
    from ..engine.studies import c_reference as CR

    try:
        r = CR.c_reference_ns(seconds=5.0, repeats=5)
    except (UndertoneError, OSError) as exc:          # no compiler: the row says so
        _say(f"C reference not measured: {exc}")
        return {"error": str(exc)}
    r["voices_128"] = CR.c_reference_voices(r["ns_per_sample"], frames=128, rate=48000.0)
    c128 = next((c["ceiling"] for c in ceilings
                 if c["block"] == 128 and c["preset"] == "violin-g"), None)
    r["ceiling_128"] = c128
    r["ratio_128"] = c128 / r["voices_128"] if c128 is not None else None
    runs = ", ".join(f"{x:.1f}" for x in r["runs"])
    _say(f"C reference {r['ns_per_sample']:.1f} ns/sample (runs {runs}; {r['compiler']} "
         f"{r['flags']}, N={r['grid_intervals']}) = {r['voices_128']:.1f} C-reference voices "
         f"at 128 frames; ceiling {c128} / that = "
         + (f"{r['ratio_128']:.2f}" if c128 is not None else "n/a"))
    return r


def _builds(report: dict, quick: bool) -> list:
    """Issue 14: one voice and the 128-frame ceiling of each build this host can run (lane
    width from the target), each over the C reference of this run."""
    from ..engine.studies import builds as BU

    c_ref = report["c_reference"]
    rows = []
    for label, cpu in BU.host_builds(quick):
        if cpu is None:             # measured here the way the subprocesses measure theirs
            row = BU.this_build(quick)
        else:
            _say(f"build       {label}: timing it in a subprocess (NUMBA_CPU_NAME={cpu}; "
                 "a cold compile the first time)")
            try:
                row = BU.other_build(cpu, quick)
            except (RuntimeError, OSError, subprocess.TimeoutExpired) as exc:
                _say(f"build       {label} not measured: {exc}")
                rows.append({"build": label, "error": str(exc)})
                continue
        row["build"] = label
        if "error" not in c_ref:
            row["voice_vs_c"] = row["voice_ns"] / c_ref["ns_per_sample"]
            row["ceiling_vs_c_voices"] = row["ceiling_128"] / c_ref["voices_128"]
            row["ceiling_f32_vs_c_voices"] = row["ceiling_128_f32"] / c_ref["voices_128"]
        rows.append(row)
        ratio = ("" if "error" in c_ref else
                 f"; one voice x{row['voice_vs_c']:.2f} of C, ceiling / C-reference voices "
                 f"{row['ceiling_vs_c_voices']:.2f} (float32 lanes "
                 f"{row['ceiling_f32_vs_c_voices']:.2f})")
        _say(f"build       {label:<15} {row['target']} width {row['lane_width']} "
             f"{'FMA' if row['fma'] else 'no FMA'}: one voice {row['voice_ns']:.1f} ns/sample, "
             f"ceiling {row['ceiling_128']} voices at 128 frames, float32 lanes (width "
             f"{row['lane_width_f32']}) {row['ceiling_128_f32']}{ratio}")
    return rows


def _builds_markdown(report: dict) -> list:
    """Issue 14's table: each build this host ran, beside the C reference of the same run."""
    rows = [r for r in report["builds"] if "error" not in r]
    cr = report.get("c_reference", {})
    have_c = "error" not in cr and "ns_per_sample" in cr
    out = ["", "## Builds: lane width from the target (issue 14, same run)", "",
           "| figure | " + " | ".join(f"{r['build']} ({r['target']}, width {r['lane_width']}, "
                                      f"{'FMA' if r['fma'] else 'no FMA'})" for r in rows) + " |",
           "|---|" + "---|" * len(rows),
           "| one violin G voice, one-string kernel (ns/sample) | "
           + " | ".join(f"{r['voice_ns']:.1f}" for r in rows) + " |"]
    if have_c:
        out.append(f"| C reference, same run (ns/sample) | "
                   + " | ".join(f"{cr['ns_per_sample']:.1f}" for _ in rows) + " |")
    out.append("| polyphony ceiling, 128 frames, p99 < 50 % | "
               + " | ".join(f"{r['ceiling_128']} voices (p99 {r['p99_us'] or 0:.0f} us)"
                            for r in rows) + " |")
    out.append("| polyphony ceiling, float32 lanes, 128 frames, p99 < 50 % | "
               + " | ".join(f"{r['ceiling_128_f32']} voices, width {r['lane_width_f32']} "
                            f"(p99 {r['p99_us_f32'] or 0:.0f} us)" for r in rows) + " |")
    if have_c:
        out.append(f"| ceiling / C-reference voices ({cr['voices_128']:.1f}) | "
                   + " | ".join(f"**{r['ceiling_vs_c_voices']:.2f}**" for r in rows) + " |")
        out.append(f"| float32 lanes: ceiling / C-reference voices | "
                   + " | ".join(f"**{r['ceiling_f32_vs_c_voices']:.2f}**" for r in rows) + " |")
        out.append("| one voice / C reference | "
                   + " | ".join(f"{r['voice_vs_c']:.2f}" for r in rows) + " |")
    for r in report["builds"]:
        if "error" in r:
            out.append(f"\n{r['build']}: not measured ({r['error']}).")
    return out


def _ceilings(blocks, quick) -> list:
    return [_ceiling(block, quick) for block in blocks]


def _ceiling(block: int, quick: bool, preset: str = "violin-g") -> dict:
    r = B.polyphony_ceiling(block, seconds=1.0 if quick else 1.5, repeats=3, preset=preset)
    m = r.get("measured", {})
    spread = ", ".join(f"{x:.0f}" for x in m.get("p99_us_runs", []))
    _say(f"ceiling     {block:4d} frames{'' if preset == 'violin-g' else ' ' + preset}: "
         f"{r['ceiling']} voices with p99 {m.get('p99_us', 0):.0f} us (median of runs: "
         f"{spread}) < {100 * B.CEILING_FRACTION:.0f}% of {m.get('period_us', 0):.0f} us")
    return {"block": block, "preset": preset, "ceiling": r["ceiling"], "measured": m,
            "tried": sorted(r["tried"])}


def _plugin_core() -> list | None:
    """The plugin's native core against Engine.process (issue 13), both builds that
    build-plugin ships (this CPU, and x86-64-v3 for any AVX2 machine), if it can be built."""
    from ..engine.errors import UndertoneError

    rows = []
    for cpu in ("native", "x86-64-v3"):
        try:
            rows.append(_plugin_core_row(B.plugin_core(cpu=cpu)))
        except (UndertoneError, OSError) as exc:          # no compiler: say so, go on
            _say(f"plugin core not measured: {exc}")
            return None
    return rows


def _plugin_core_row(r: dict) -> dict:
    act = ", ".join(f"{rate} Hz {a['median_ms']:.2f} ms (max {a['max_ms']:.2f})"
                    for rate, a in r["activation"].items())
    _say(f"plugin core {r['cpu']:<9} {r['preset']} {r['notes']} notes, {r['block']} frames: ut_process "
         f"{r['core_us']:.1f} us vs Engine.process {r['engine_us']:.1f} us per block "
         f"(x{r['ratio']:.2f}, medians of {len(r['core_us_runs'])}); ut_activate {act}; "
         f"core built in {r['build_s']:.1f} s")
    return r


def _write(path, text):
    from pathlib import Path

    with atomic_path(Path(check_output_path(path, {Path(path).suffix: "out"}))) as tmp:
        Path(tmp).write_text(text, encoding="utf-8")


def _percent(fraction) -> str:
    return "n/a" if fraction is None else f"{100 * fraction:.1f}%"


def _machine() -> dict:
    import numba
    import numpy

    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(l.split(":", 1)[1].strip() for l in fh if l.startswith("model name"))
    except (OSError, StopIteration):
        pass
    from ..engine.kernels import _target
    from ..engine.kernels import string_lanes as SL

    _, target, _ = _target.numba_target()
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "numpy": numpy.__version__, "numba": numba.__version__,
            "numba_target": target, "lane_width": SL.LANES, "fma": _target.has_fma(),
            "date": datetime.date.today().isoformat()}


def _issue11_markdown(iv: dict) -> list:
    out = ["", f"## Issue 11 voices ({iv['sample_rate_hz'] / 1000:g} kHz, {iv['block']}-frame "
               "calls)", "",
           "Through the engine, one note held, the instrument preset at its defaults; "
           "\"no note\": the same engine with nothing sounding.", "",
           "| instrument | note | key | string, stop (st) | bowing | ear | modes | ns/sample "
           "| [min, max] | no note (ns/sample) | real-time factor |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in iv["engine"]:
        out.append(f"| {r['instrument']} | {r['label']} | {r['key']} | {r['string']}, "
                   f"{r['pitch_semitones']:.2f} | {r['bowing']} | "
                   f"{'on' if r['intonation'] >= 0.5 else 'off'} | {r['modes']} | "
                   f"{r['ns_per_sample']:.1f} | [{r['ns_per_sample_min']:.1f}, "
                   f"{r['ns_per_sample_max']:.1f}] | {r['idle_ns_per_sample']:.1f} | "
                   f"{r['real_time_factor']:.0f} |")
    out += ["", "The single-string renderer (`render`), the string preset's own bowing; a "
                f"note shorter than {OVERSAMPLE_PERIOD:g} samples runs at twice the rate (ns "
                "per output sample).",
            "", "| string | note | stop (st) | steps per sample | modes | ns/sample | "
                "[min, max] | real-time factor |", "|---|---|---|---|---|---|---|---|"]
    for r in iv["render"]:
        out.append(f"| {r['preset']} | {r['label']} | {r['pitch_semitones']:g} | "
                   f"{r['oversample']} | {r['modes']} | {r['ns_per_sample']:.1f} | "
                   f"[{r['ns_per_sample_min']:.1f}, {r['ns_per_sample_max']:.1f}] | "
                   f"{r['real_time_factor']:.0f} |")
    if "ceiling" in iv:
        c = iv["ceiling"]
        mm = c["measured"]
        out += ["", f"Polyphony ceiling at {c['block']} frames with `{c['preset']}`'s poly "
                    f"engine ({c['bowing']}): {c['ceiling']} voices, p99 "
                    f"{mm.get('p99_us', 0):.0f} us of {mm.get('period_us', 0):.0f} us (the "
                    f"ceiling table below: `violin-g`, {_bowing_text('violin-g')})."]
    return out


def markdown(report: dict) -> str:
    m = report["machine"]
    out = ["# Benchmark results", "",
           f"Machine: {m['cpu']}, {m['cores']} cores; Python {m['python']}, numpy {m['numpy']}, "
           f"numba {m['numba']} (target {m.get('numba_target', '?')}, lane width "
           f"{m.get('lane_width', '?')} float64, FMA {'yes' if m.get('fma') else 'no'}); "
           f"{m['date']}. Medians over repeated runs, spread in brackets.",
           "", "## Per-voice cost (string + bow + body, 128-frame calls)", "",
           "| string | rate (kHz) | modes | ns/sample | [min, max] | real-time factor | "
           "flops/sample | % of core peak |", "|---|---|---|---|---|---|---|---|"]
    for r in report["per_voice"]:
        out.append(f"| {r['preset']} | {r['sample_rate_hz'] / 1000:g} | {r['modes']} | "
                   f"{r['ns_per_sample']:.1f} | [{r['ns_per_sample_min']:.1f}, "
                   f"{r['ns_per_sample_max']:.1f}] | {r['real_time_factor']:.0f} | "
                   f"{r['flops_per_sample']:.0f} | {_percent(r['fraction_of_peak'])} |")
    if "issue11_voices" in report:
        out += _issue11_markdown(report["issue11_voices"])
    if "block_sweep" in report:
        out += ["", "## Block-size sweep (poly violin G, all voices bowed, 48 kHz)", "",
                "| voices | frames | period (us) | p50 (us) | p99 (us) | max (us) | p99 / period |",
                "|---|---|---|---|---|---|---|"]
        for r in report["block_sweep"]:
            out.append(f"| {r['voices']} | {r['block']} | {r['period_us']:.0f} | "
                       f"{r['p50_us']:.1f} | {r['p99_us']:.1f} | {r['max_us']:.1f} | "
                       f"{100 * r['p99_fraction']:.0f}% |")
    out += ["", f"## Polyphony ceiling (p99 under {100 * B.CEILING_FRACTION:.0f}% of the period, "
                "one core; p99: the median of the runs' p99)", "",
            "| frames | voices | p50 (us) | p99 (us) | [p99 of each run] | period (us) |",
            "|---|---|---|---|---|---|"]
    for r in report["ceilings"]:
        mm = r["measured"]
        runs = ", ".join(f"{x:.0f}" for x in mm.get("p99_us_runs", []))
        out.append(f"| {r['block']} | {r['ceiling']} | {mm.get('p50_us', 0):.0f} | "
                   f"{mm.get('p99_us', 0):.0f} | [{runs}] | {mm.get('period_us', 0):.0f} |")
    cr = report.get("c_reference")
    if cr:
        out += ["", "## C reference (same run)", "",
                "| C ns/sample | C-reference voices (128 frames) | ceiling / C-reference voices |",
                "|---|---|---|",
                f"| {cr['ns_per_sample']:.1f} | {cr['voices_128']:.1f} | {cr['ratio_128']:.2f} |"
                if "error" not in cr and cr.get("ratio_128") is not None else
                f"| not measured: {cr.get('error', 'no 128-frame ceiling')} | | |"]
    if report.get("builds"):
        out += _builds_markdown(report)
    out += ["", "## Start-up (fresh process to the first processed block)", "",
            f"- warm (numba cache filled): {_start_text(report['warm_start'])}"]
    lib = report.get("warm_start_aot")
    if lib:
        out.append(f"- warm (engine library, `undertone build-engine`, {_built_text(lib)}): "
                   f"{_start_text(lib)}" if "error" not in lib else
                   f"- warm (engine library): not measured: {lib['error']}")
    for key, label in (("play_start_aot", "engine library"), ("play_start", "numba's cache")):
        ps = report.get(key)
        if ps:
            out.append(f"- `undertone play`, launch to JACK running its callback ({label}): "
                       f"{_start_text(ps)}, back ends {ps['backend']}" if "error" not in ps
                       else f"- `undertone play` ({label}): not measured: {ps['error']}")
    if "cold_start" in report:
        out.append(f"- cold (empty cache, two compile helpers): "
                   f"{_start_text(report['cold_start'])}")
    if "parallel" in report:
        par = report["parallel"]
        out.append(f"- while measuring, two busy processes got {par['cores']:.2f} cores' worth "
                   f"(one alone {par['solo_s']:.2f} s, two at once {par['together_s']:.2f} s "
                   f"each): the helpers' gain depends on it")
    if "cold_start_serial" in report:
        out.append(f"- cold (empty cache, helpers off: `UNDERTONE_PREBUILD=0`): "
                   f"{_start_text(report['cold_start_serial'])}")
    if "memory" in report:
        out += ["", "## Memory (audio state owned by the engine at 48 kHz, 128 frames)", "",
                "| instrument | voices | KiB | KiB per voice |", "|---|---|---|---|"]
        for mm in report["memory"]:
            out.append(f"| {mm['instrument']} | {mm['voices']} | {mm['bytes'] / 1024:.1f} | "
                       f"{mm['bytes_per_voice'] / 1024:.1f} |")
    return "\n".join(out) + "\n"
