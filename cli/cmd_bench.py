"""``undertone bench``: how fast the engine runs on this machine."""

from __future__ import annotations

import json
import platform

from engine import benchmark as B
from engine.adapters.audiofile import atomic_path, check_output_path


def register(sub) -> None:
    p = sub.add_parser("bench", help="measure per-voice cost and start-up time")
    p.add_argument("--quick", action="store_true", help="fewer, shorter runs (under a minute)")
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    p.add_argument("--markdown", metavar="FILE", help="also write the figures as a markdown table")
    p.set_defaults(func=run)


def run(args) -> int:
    for path in (args.json, args.markdown):
        if path:
            check_output_path(path, {".json": "JSON", ".md": "MD"})
    repeats, seconds = (3, 0.5) if args.quick else (7, 2.0)
    rows = []
    cases = [("violin-g", 48000.0)] if args.quick else [
        (name, rate) for name in ("violin-g", "violin-d", "violin-a", "violin-e", "cello-c")
        for rate in (44100.0, 48000.0, 96000.0)]
    for name, rate in cases:
        r = B.per_voice_cost(name, rate, seconds=seconds, repeats=repeats)
        rows.append(r)
        print(f"{name:<10} {rate / 1000:5.1f} kHz  {r['modes']:4d} modes  "
              f"{r['ns_per_sample']:7.1f} ns/sample (min {r['ns_per_sample_min']:.1f}, "
              f"max {r['ns_per_sample_max']:.1f})  real-time factor {r['real_time_factor']:6.1f}",
              flush=True)
    warm = B.start_up_s(repeats=repeats)
    print(f"warm start  {warm['seconds']:.2f} s to the first block (median of {warm['repeats']}, "
          f"{warm['min']:.2f}-{warm['max']:.2f} s)")
    report = {"machine": _machine(), "per_voice": rows, "warm_start": warm}
    if args.json:
        with atomic_path(check_output_path(args.json, {".json": "JSON"})) as tmp:
            with open(tmp, "w") as fh:
                json.dump(report, fh, indent=2)
    if args.markdown:
        with atomic_path(check_output_path(args.markdown, {".md": "MD"})) as tmp:
            with open(tmp, "w") as fh:
                fh.write(_markdown(report))
    return 0


def _machine() -> dict:
    import numba
    import numpy

    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(l.split(":", 1)[1].strip() for l in fh if l.startswith("model name"))
    except (OSError, StopIteration):
        pass
    import os
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "numpy": numpy.__version__, "numba": numba.__version__}


def _markdown(report: dict) -> str:
    m = report["machine"]
    lines = [f"Machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}, "
             f"numpy {m['numpy']}, numba {m['numba']}", "",
             "| preset | rate (kHz) | modes | ns/sample (median) | min | max | real-time factor |",
             "|---|---|---|---|---|---|---|"]
    for r in report["per_voice"]:
        lines.append(f"| {r['preset']} | {r['sample_rate_hz'] / 1000:g} | {r['modes']} | "
                     f"{r['ns_per_sample']:.1f} | {r['ns_per_sample_min']:.1f} | "
                     f"{r['ns_per_sample_max']:.1f} | {r['real_time_factor']:.1f} |")
    w = report["warm_start"]
    lines += ["", f"Warm start to the first block: {w['seconds']:.2f} s (median of {w['repeats']})",
              ""]
    return "\n".join(lines)
