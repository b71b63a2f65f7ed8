"""Chromatic scales of the instrument presets through ``undertone render``, note by note.

    python benchmarks/scale_tables.py [--old TREE] [--markdown FILE]

For each instrument (violin G3..C7, viola C3..F6, cello C2..E5, double bass
E1..G4) at 44.1 and 48 kHz with velocities 50 and 110, and at 96 kHz with
velocity 80: a MIDI scale (a note every 1.05 s, 0.9 s long) rendered by this
checkout's CLI with its probe, each note's pitch (cents against equal
temperament, autocorrelation from 0.4 s after the onset) and, where it is not
Helmholtz motion, the regime of the voice playing it. ``--old TREE`` renders
the same files with another checkout's CLI too (pitch only: older trees have no
MIDI probe), e.g. a worktree of the commit before a change.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import soundfile as sf

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from undertone.engine.studies import analysis as A  # noqa: E402
from scales import NOTE_S, PITCH_FROM_S, RANGES, measure, write_scale  # noqa: E402

NAMES = ("C", "C#", "D", "D#", "E", "F", "F#", "G", "G#", "A", "A#", "B")
CASES = ([(i, r, v) for i in RANGES for r in (44100.0, 48000.0) for v in (50, 110)]
         + [(i, 96000.0, 80) for i in RANGES])
TOLERANCE_CENTS = 5.0


def _cli(tree: Path, tmp: Path) -> tuple[list, dict]:
    """How to run ``tree``'s CLI: (command, environment). A tree laid out as the
    ``undertone`` package (undertone/, engine/, cli/, presets/) runs as that package,
    its folders gathered under one name in ``tmp`` as an install does; an older tree
    runs its top-level ``cli.main``."""
    if not (tree / "undertone" / "__main__.py").is_file():
        return [sys.executable, "-m", "cli.main"], {**os.environ, "PYTHONPATH": str(tree)}
    pkg = tmp / f"pkg-{abs(hash(str(tree)))}" / "undertone"
    if not pkg.is_dir():
        pkg.mkdir(parents=True)
        for part in ("engine", "cli", "presets"):
            (pkg / part).symlink_to(tree / part, target_is_directory=True)
        for f in (tree / "undertone").glob("*.py"):
            (pkg / f.name).write_bytes(f.read_bytes())
    return [sys.executable, "-m", "undertone"], {**os.environ, "PYTHONPATH": str(pkg.parent)}


def _render(tree: Path, preset: str, mid: Path, rate: float, wav: Path, probe=None):
    cmd, env = _cli(tree, wav.parent)
    cmd += ["render", str(mid), "--preset", preset, "--sample-rate", str(int(rate)),
            "--float32", "--tail", "0.3", "--quiet", "-o", str(wav)]
    if probe is not None:
        cmd += ["--probe", str(probe)]
    subprocess.run(cmd, cwd=tree, check=True, env=env)
    x, _ = sf.read(str(wav), dtype="float64")
    return x if x.ndim == 1 else x[:, 0]


def _pitches(x, rate, keys, onsets):
    out = []
    for key, t in zip(keys, onsets):
        a, b = int((t + PITCH_FROM_S) * rate), int((t + NOTE_S) * rate)
        f0 = 440.0 * 2.0 ** ((key - 69) / 12.0)
        period, _ = A.autocorr_period_s(x[a:b], rate, min_period_s=0.75 / f0,
                                        max_period_s=1.4 / f0)
        out.append(1200.0 * math.log2(1.0 / (period * f0)) if math.isfinite(period)
                   else math.nan)
    return out


def _name(key: int) -> str:
    return f"{NAMES[key % 12]}{key // 12 - 1}"


def tables(old: Path | None) -> str:
    lines = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for inst, rate, vel in CASES:
            lo, hi = RANGES[inst]
            keys = list(range(lo, hi + 1))
            mid = tmp / "scale.mid"
            onsets = write_scale(mid, lo, hi, vel)
            lines.append(f"### {inst}, {rate / 1000:g} kHz, velocity {vel}")
            if old is not None:
                before = _pitches(_render(old, inst, mid, rate, tmp / "o.wav"), rate, keys,
                                  onsets)
                ok = sum(abs(c) <= TOLERANCE_CENTS for c in before)
                lines.append(f"- before: {ok}/{len(keys)} within 5 c: " + " ".join(
                    f"{_name(k)} {c:+.0f}" for k, c in zip(keys, before)))
            x = _render(ROOT, inst, mid, rate, tmp / "n.wav", probe=tmp / "p.npz")
            with np.load(str(tmp / "p.npz")) as p:
                probe = {k: p[k] for k in p.files}
            notes = measure(x, probe, rate, keys, onsets)
            ok = sum(abs(n.cents) <= TOLERANCE_CENTS and n.label == "Helmholtz" for n in notes)
            lines.append(f"- after: {ok}/{len(keys)} within 5 c and Helmholtz: " + " ".join(
                f"{_name(n.key)} {n.cents:+.1f}" + ("" if n.label == "Helmholtz"
                                                     else f" [{n.label}]") for n in notes))
            lines.append("")
            print(f"{inst} {rate / 1000:g} kHz velocity {vel}: done", file=sys.stderr,
                  flush=True)
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--old", metavar="TREE", help="another checkout to render the same scales")
    p.add_argument("--markdown", metavar="FILE", help="write the tables here too")
    args = p.parse_args(argv)
    old = Path(args.old).resolve() if args.old else None
    if old is not None and not (old / "cli" / "main.py").is_file():
        print(f"error: --old {args.old}: not an Undertone checkout (no cli/main.py)",
              file=sys.stderr)
        return 2
    text = tables(old)
    print(text)
    if args.markdown:
        Path(args.markdown).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
