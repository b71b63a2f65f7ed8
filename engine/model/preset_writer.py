"""Writing presets: an instrument and its parameter values as a version-2 TOML file.

Floats are written with ``repr``, which TOML reads back to the same bits, and
both tension and linear density are stored, so save -> load -> render gives
the same samples.
"""

from __future__ import annotations

import math

from . import params as P
from .instrument import Instrument
from .presets import INSTRUMENT_VERSION


def _value(x) -> str:
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        if not math.isfinite(x):
            raise ValueError(f"cannot write {x!r} to a preset")
        return repr(x)
    if isinstance(x, str):
        return '"' + x.replace("\\", "\\\\").replace('"', '\\"') + '"'
    raise TypeError(f"cannot write {type(x).__name__} to a preset")


def _table(name: str, items: dict) -> list[str]:
    lines = [f"[{name}]"] if name else []
    lines += [f"{k} = {_value(v)}" for k, v in items.items()]
    return lines + [""]


def dump_instrument(inst: Instrument, params: dict | None = None, *, name: str | None = None,
                    description: str | None = None) -> str:
    """TOML text of ``inst`` with ``params`` (parameter key -> value) as its defaults."""
    first = inst.strings[0]
    values = dict(inst.params)
    values.update(params or {})
    out = _table("", {"version": INSTRUMENT_VERSION, "name": name or inst.name,
                      "description": inst.description if description is None else description})
    out += _table("instrument", {"mode": inst.mode, "bowing": inst.bowing,
                                 "voices": int(inst.voices),
                                 "release": inst.release, "output": inst.output,
                                 "mpe": bool(inst.mpe),
                                 "pitch_bend_range_semitones":
                                     float(inst.pitch_bend_range_semitones),
                                 "precision": inst.precision})
    out += _table("params", {k: float(values[k]) for k in P.BY_KEY if k in values})
    f = first.friction
    out += _table("friction", {"law": f.law, "mu_s": f.mu_s, "mu_d": f.mu_d, "v0_mps": f.v0_mps})
    out += ["[body]", f"direct = {_value(first.body.direct)}", "modes = ["]
    for m in first.body.modes:
        out.append(f"  {{ freq_hz = {_value(m.freq_hz)}, q = {_value(m.q)}, "
                   f"gain = {_value(m.gain)} }},")
    out += ["]", ""]
    names = inst.string_names or tuple(f"string {i + 1}" for i in range(len(inst.strings)))
    for pre, sname in zip(inst.strings, names):
        s = pre.string
        out += _table("[strings]", {
            "name": sname, "length_m": s.length_m, "f0_hz": s.f0_hz,
            "tension_n": s.tension_n, "linear_density_kg_m": s.linear_density_kg_m,
            "inharmonicity": s.inharmonicity, "t60_low_s": s.t60_low_s,
            "t60_low_hz": s.t60_low_hz, "t60_high_s": s.t60_high_s,
            "t60_high_hz": s.t60_high_hz})
    for m in inst.midi_map:
        out += _table("[midi.map]", {"source": m.source, "target": m.target,
                                     "min": float(m.min), "max": float(m.max),
                                     "curve": m.curve, "invert": bool(m.invert)})
    if inst.demo:
        out += _table("demo", {"file": inst.demo, **inst.expect})
    return "\n".join(out)
