"""Presets: TOML files describing a string, its bow and its body (found by ``library``).

A preset is validated completely when it is loaded; every error names the file,
the field and the allowed range, so a sound designer can fix it without reading
code. Format (version 1)::

    version = 1
    name = "violin-g"
    description = "one line"

    [string]            # length_m, f0_hz, and one of: tension_n |
                        # linear_density_kg_m | diameter_mm + material_density_kg_m3
    [loss]              # t60_low_s at t60_low_hz, t60_high_s at t60_high_hz
    [friction]          # law = "hyperbolic" | "exponential", mu_s, mu_d, v0_mps
    [bow]               # default bow_force_n, bow_speed_mps, bow_beta (parameter table)
    [body]              # direct, modes = [{freq_hz, q, gain}, ...]
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

from . import params as P
from .body import BodyMode, BodySpec
from .bow import LAWS, FrictionSpec
from ..errors import ParameterError, PresetError
from .library import available, builtin_dir, resolve  # noqa: F401  (the look-up, re-exported)
from .string import (StringSpec, density_from_tension, solid_density,
                     tension_from_density)

FORMAT_VERSION = 1          # a single string
INSTRUMENT_VERSION = 2      # an instrument: strings (or poly voices), MIDI mapping, parameters
PRESET_DIR = builtin_dir()          # the shipped presets
MAX_BODY_MODES = 16

# (min, max) of every numeric field, with its unit; the one place they are stated.
STRING_FIELDS = {
    "length_m": (0.05, 2.0, "m"),
    "f0_hz": (20.0, 5000.0, "Hz"),
    "tension_n": (1.0, 2000.0, "N"),
    "linear_density_kg_m": (1e-5, 0.2, "kg/m"),
    "diameter_mm": (0.05, 5.0, "mm"),
    "material_density_kg_m3": (500.0, 25000.0, "kg/m^3"),
    "inharmonicity": (0.0, 0.01, ""),
}
LOSS_FIELDS = {
    "t60_low_s": (0.001, 60.0, "s"),
    "t60_low_hz": (10.0, 20000.0, "Hz"),
    "t60_high_s": (0.001, 60.0, "s"),
    "t60_high_hz": (10.0, 20000.0, "Hz"),
}
FRICTION_FIELDS = {
    "mu_s": (0.05, 2.0, ""),
    "mu_d": (0.0, 2.0, ""),
    "v0_mps": (0.001, 5.0, "m/s"),
}
BODY_FIELDS = {"direct": (0.0, 2.0, "")}
BODY_MODE_FIELDS = {
    "freq_hz": (20.0, 20000.0, "Hz"),
    "q": (0.5, 200.0, ""),
    "gain": (-10.0, 10.0, ""),
}
BOW_KEYS = ("bow_force_n", "bow_speed_mps", "bow_beta")
SECTIONS = ("string", "loss", "friction", "bow", "body")
TOP_KEYS = ("version", "name", "description", "demo") + SECTIONS


@dataclass(frozen=True)
class Preset:
    name: str
    description: str
    string: StringSpec
    friction: FrictionSpec
    body: BodySpec
    bow: dict = field(default_factory=dict)
    source: str = ""


def load(name_or_path: str) -> Preset:
    """A single string: a version-1 preset, or the lowest string of an instrument."""
    data, source = _read(name_or_path)
    return from_dict(data, source)


def load_instrument(name_or_path: str):
    """An instrument; a version-1 string preset migrates to a one-string instrument."""
    data, source = _read(name_or_path)
    return instrument_from_dict(data, source)


def parse(text: str, source: str = "<preset>") -> Preset:
    return from_dict(_loads(text, source), source)


def _loads(text: str, source: str) -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise PresetError(f"{source}:{_toml_line(exc)}: malformed TOML: {exc}") from None


def _read(name_or_path: str) -> tuple[dict, str]:
    path = resolve(name_or_path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise PresetError(f"{path}: cannot read: {exc}") from None
    return _loads(text, str(path)), str(path)


def _version(data: dict, source: str) -> int:
    version = data.get("version", FORMAT_VERSION)
    if isinstance(version, bool) or not isinstance(version, int) or version not in (
            FORMAT_VERSION, INSTRUMENT_VERSION):
        raise PresetError(f"{source}: version = {version!r} is not supported; this Undertone "
                          f"reads versions {FORMAT_VERSION} (string) and {INSTRUMENT_VERSION} "
                          f"(instrument)")
    return version


def _toml_line(exc: Exception) -> str:
    line = getattr(exc, "lineno", None)
    if line is None:
        match = re.search(r"line (\d+)", str(exc))
        line = match.group(1) if match else "?"
    return str(line)


def from_dict(data: dict, source: str = "<preset>") -> Preset:
    """A single-string preset; an instrument file gives its lowest string."""
    if _version(data, source) == INSTRUMENT_VERSION:
        return instrument_from_dict(data, source).strings[0]
    v = _Validator(source)
    v.keys(data, TOP_KEYS, "")
    name = v.text(data, "name", default=Path(source).stem)
    description = v.text(data, "description", default="")
    for section in ("string", "loss", "friction"):
        if not isinstance(data.get(section), dict):
            raise PresetError(f"{source}: missing table [{section}]")
    string = _string(v, data["string"], data["loss"])
    friction = _friction(v, data["friction"])
    body = _body(v, data.get("body", {}))
    bow = _bow(v, data.get("bow", {}))
    return Preset(name, description, string, friction, body, bow, source)


def _string(v, s: dict, loss: dict) -> StringSpec:
    v.keys(s, tuple(STRING_FIELDS), "string")
    v.keys(loss, tuple(LOSS_FIELDS), "loss")
    length = v.number(s, "string", "length_m", STRING_FIELDS, required=True)
    f0 = v.number(s, "string", "f0_hz", STRING_FIELDS, required=True)
    given = [k for k in ("tension_n", "linear_density_kg_m", "diameter_mm") if k in s]
    both = set(given) == {"tension_n", "linear_density_kg_m"}
    if len(given) != 1 and not both:
        raise PresetError(
            f"{v.source}: [string] needs exactly one of tension_n, linear_density_kg_m, "
            f"diameter_mm (with material_density_kg_m3); got {given or 'none'}")
    if both:
        # Saved presets carry both, so that a round trip is exact to the last bit.
        tension = v.number(s, "string", "tension_n", STRING_FIELDS)
        mu = v.number(s, "string", "linear_density_kg_m", STRING_FIELDS)
        implied = tension_from_density(length, f0, mu)
        if abs(implied - tension) > 1e-9 * tension:
            raise PresetError(f"{v.source}: string.tension_n = {tension:g} N and "
                              f"string.linear_density_kg_m = {mu:g} kg/m disagree (that "
                              f"density gives {implied:.6g} N at {f0:g} Hz); give one of them")
    elif "tension_n" in s:
        tension = v.number(s, "string", "tension_n", STRING_FIELDS)
        mu = density_from_tension(length, f0, tension)
    elif "linear_density_kg_m" in s:
        mu = v.number(s, "string", "linear_density_kg_m", STRING_FIELDS)
        tension = tension_from_density(length, f0, mu)
    else:
        d_m = v.number(s, "string", "diameter_mm", STRING_FIELDS) * 1e-3
        rho = v.number(s, "string", "material_density_kg_m3", STRING_FIELDS, required=True)
        mu = solid_density(d_m, rho)
        tension = tension_from_density(length, f0, mu)
    if not (STRING_FIELDS["tension_n"][0] <= tension <= STRING_FIELDS["tension_n"][1]):
        raise PresetError(f"{v.source}: [string] gives a tension of {tension:.4g} N; "
                          f"allowed 1 .. 2000 N")
    inharm = v.number(s, "string", "inharmonicity", STRING_FIELDS, default=0.0)
    vals = {k: v.number(loss, "loss", k, LOSS_FIELDS, required=True) for k in LOSS_FIELDS}
    if vals["t60_high_hz"] <= vals["t60_low_hz"]:
        raise PresetError(f"{v.source}: loss.t60_high_hz ({vals['t60_high_hz']:g} Hz) must be "
                          f"above loss.t60_low_hz ({vals['t60_low_hz']:g} Hz)")
    if vals["t60_high_s"] > vals["t60_low_s"]:
        raise PresetError(f"{v.source}: loss.t60_high_s ({vals['t60_high_s']:g} s) must not "
                          f"exceed loss.t60_low_s ({vals['t60_low_s']:g} s): a string loses "
                          f"high partials faster")
    spec = StringSpec(length, f0, tension, mu, inharm, **vals)
    sigma0, _ = spec.loss_rates()
    if sigma0 < 0.0:
        raise PresetError(f"{v.source}: the [loss] T60s imply a negative loss rate at 0 Hz "
                          f"({sigma0:.3g} 1/s); raise loss.t60_high_s or lower loss.t60_low_s")
    return spec


def _friction(v, f: dict) -> FrictionSpec:
    v.keys(f, ("law",) + tuple(FRICTION_FIELDS), "friction")
    law = f.get("law", "hyperbolic")
    if law not in LAWS:
        raise PresetError(f"{v.source}: friction.law = {law!r}; allowed: {', '.join(LAWS)}")
    mu_s = v.number(f, "friction", "mu_s", FRICTION_FIELDS, required=True)
    mu_d = v.number(f, "friction", "mu_d", FRICTION_FIELDS, required=True)
    v0 = v.number(f, "friction", "v0_mps", FRICTION_FIELDS, required=True)
    if mu_d >= mu_s:
        raise PresetError(f"{v.source}: friction.mu_d = {mu_d:g} must be below "
                          f"friction.mu_s = {mu_s:g}")
    return FrictionSpec(law, mu_s, mu_d, v0)


def _body(v, b: dict) -> BodySpec:
    if not isinstance(b, dict):
        raise PresetError(f"{v.source}: body must be a table")
    v.keys(b, ("direct", "modes"), "body")
    direct = v.number(b, "body", "direct", BODY_FIELDS, default=1.0)
    modes_raw = b.get("modes", [])
    if not isinstance(modes_raw, list) or len(modes_raw) > MAX_BODY_MODES:
        raise PresetError(f"{v.source}: body.modes must be a list of at most "
                          f"{MAX_BODY_MODES} tables {{freq_hz, q, gain}}")
    modes = []
    for i, m in enumerate(modes_raw):
        where = f"body.modes[{i}]"
        if not isinstance(m, dict):
            raise PresetError(f"{v.source}: {where} must be a table {{freq_hz, q, gain}}")
        v.keys(m, tuple(BODY_MODE_FIELDS), where)
        modes.append(BodyMode(*(v.number(m, where, k, BODY_MODE_FIELDS, required=True)
                                for k in BODY_MODE_FIELDS)))
    return BodySpec(tuple(modes), direct)


def _bow(v, b: dict) -> dict:
    if not isinstance(b, dict):
        raise PresetError(f"{v.source}: bow must be a table")
    v.keys(b, BOW_KEYS, "bow")
    try:
        return {k: P.param(k).check(b[k], where=f"{v.source}: bow") for k in BOW_KEYS if k in b}
    except ParameterError as exc:
        raise PresetError(str(exc)) from None


class _Validator:
    """Field checks that know which file they are reading."""

    def __init__(self, source: str):
        self.source = source

    def keys(self, table: dict, allowed: tuple, where: str) -> None:
        if not isinstance(table, dict):
            raise PresetError(f"{self.source}: {where} must be a table")
        for key in table:
            if key not in allowed:
                name = f"{where}.{key}" if where else key
                raise PresetError(f"{self.source}: unknown field {name}; "
                                  f"allowed: {', '.join(allowed)}")

    def text(self, table: dict, key: str, default: str) -> str:
        value = table.get(key, default)
        if not isinstance(value, str):
            raise PresetError(f"{self.source}: {key} must be a string, got {value!r}")
        return value

    def number(self, table: dict, where: str, key: str, spec: dict, *,
               required: bool = False, default: float | None = None) -> float:
        lo, hi, unit = spec[key]
        name = f"{where}.{key}"
        if key not in table:
            if required or default is None:
                raise PresetError(f"{self.source}: missing field {name} "
                                  f"({lo:g} .. {hi:g} {unit})".rstrip())
            return default
        value = table[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise PresetError(f"{self.source}: {name} must be a number in "
                              f"{lo:g} .. {hi:g} {unit}, got {value!r}".rstrip())
        value = float(value)
        if not math.isfinite(value) or not (lo <= value <= hi):
            raise PresetError(f"{self.source}: {name} = {value:g} is out of range; "
                              f"allowed {lo:g} .. {hi:g} {unit}".rstrip())
        return value


# --- version 2: instruments -------------------------------------------------------
INSTRUMENT_TOP = ("version", "name", "description", "instrument", "friction", "body",
                  "params", "strings", "midi", "demo")
INSTRUMENT_FIELDS = ("mode", "voices", "release", "output", "mpe", "pitch_bend_range_semitones",
                     "bowing", "precision")
STRING_TABLE_KEYS = ("name",) + tuple(STRING_FIELDS) + tuple(LOSS_FIELDS)
DEMO_KEYS = ("file", "start_s", "end_s", "expect_pitch_hz", "expect_ratio", "nominal_f0_hz")


def instrument_from_dict(data: dict, source: str = "<preset>"):
    from .instrument import BOWINGS, MODES, OUTPUTS, PRECISIONS, RELEASES, MAX_VOICES, Instrument

    version = _version(data, source)
    if version == FORMAT_VERSION:
        demo, expect = _demo(_Validator(source), data.get("demo", {}), source)
        return _migrate_v1(from_dict(data, source), demo, expect)
    v = _Validator(source)
    v.keys(data, INSTRUMENT_TOP, "")
    name = v.text(data, "name", default=Path(source).stem)
    description = v.text(data, "description", default="")
    inst = data.get("instrument", {})
    v.keys(inst, INSTRUMENT_FIELDS, "instrument")
    mode = _choice(v, inst, "mode", MODES, "strings")
    release = _choice(v, inst, "release", RELEASES, "lift")
    output = _choice(v, inst, "output", OUTPUTS, "body")
    bowing = _choice(v, inst, "bowing", BOWINGS, "player")
    precision = _choice(v, inst, "precision", PRECISIONS, "float64")
    voices = inst.get("voices", 1)
    if isinstance(voices, bool) or not isinstance(voices, int) or not 1 <= voices <= MAX_VOICES:
        raise PresetError(f"{source}: instrument.voices = {voices!r}; allowed 1 .. {MAX_VOICES}")
    mpe = inst.get("mpe", False)
    if not isinstance(mpe, bool):
        raise PresetError(f"{source}: instrument.mpe must be true or false, got {mpe!r}")
    bend = v.number(inst, "instrument", "pitch_bend_range_semitones",
                    {"pitch_bend_range_semitones": (0.0, 48.0, "semitones")}, default=2.0)
    if not isinstance(data.get("friction"), dict):
        raise PresetError(f"{source}: missing table [friction]")
    friction = _friction(v, data["friction"])
    body = _body(v, data.get("body", {}))
    params = _params(v, data.get("params", {}))
    params = _bowing_defaults(bowing, params)
    raw = data.get("strings")
    if not isinstance(raw, list) or not raw:
        raise PresetError(f"{source}: needs at least one [[strings]] table")
    strings, names = [], []
    for i, table in enumerate(raw):
        where = f"strings[{i}]"
        if not isinstance(table, dict):
            raise PresetError(f"{source}: {where} must be a table")
        v.keys(table, STRING_TABLE_KEYS, where)
        s_part = {k: table[k] for k in STRING_FIELDS if k in table}
        loss = {k: table[k] for k in LOSS_FIELDS if k in table}
        spec = _string(_Validator(f"{source}: {where}"), s_part, loss)
        names.append(str(table.get("name", f"string {i + 1}")))
        bow = {k: params[k] for k in BOW_KEYS if k in params}
        strings.append(Preset(f"{name}/{names[-1]}", description, spec, friction, body, bow,
                              source))
    order = sorted(range(len(strings)), key=lambda i: strings[i].string.f0_hz)
    strings = [strings[i] for i in order]
    names = [names[i] for i in order]
    midi_map = _midi(data.get("midi", {}), source)
    demo, expect = _demo(v, data.get("demo", {}), source)
    return Instrument(name, description, tuple(strings), mode, bowing, voices, release, output,
                      mpe, bend, params, midi_map, tuple(names), source, demo, expect,
                      precision)


def _migrate_v1(pre: Preset, demo: str = "", expect: dict | None = None):
    """A version-1 string preset is a one-string instrument; [bow] becomes its parameters."""
    from .instrument import Instrument

    return Instrument(pre.name, pre.description, (pre,), bowing="fixed",
                      params=_bowing_defaults("fixed", dict(pre.bow)),
                      string_names=(pre.name,), source=pre.source, demo=demo,
                      expect=expect or {})


def _bowing_defaults(bowing: str, params: dict) -> dict:
    """Fixed bowing is for research: the ear is off unless the preset turns it on."""
    if bowing == "fixed" and "intonation" not in params:
        return dict(params, intonation=0.0)
    return params


def _choice(v, table, key, allowed, default):
    value = table.get(key, default)
    if value not in allowed:
        raise PresetError(f"{v.source}: instrument.{key} = {value!r}; allowed: "
                          f"{', '.join(allowed)}")
    return value


def _params(v, table: dict) -> dict:
    if not isinstance(table, dict):
        raise PresetError(f"{v.source}: params must be a table")
    out = {}
    for key, value in table.items():
        if key not in P.BY_KEY:
            raise PresetError(f"{v.source}: unknown parameter params.{key}; known: "
                              f"{', '.join(P.BY_KEY)}")
        try:
            out[key] = P.param(key).check(value, where=f"{v.source}: params")
        except ParameterError as exc:
            raise PresetError(str(exc)) from None
    return out


def _midi(table, source):
    if not isinstance(table, dict):
        raise PresetError(f"{source}: midi must be a table")
    for key in table:
        if key != "map":
            raise PresetError(f"{source}: unknown field midi.{key}; allowed: map")
    if "map" not in table:
        return ()
    from ..midi.translator import parse_mappings

    return tuple(parse_mappings(table["map"], source))


def _demo(v, table, source):
    if not isinstance(table, dict):
        raise PresetError(f"{source}: demo must be a table")
    v.keys(table, DEMO_KEYS, "demo")
    file = table.get("file", "")
    if not isinstance(file, str):
        raise PresetError(f"{source}: demo.file must be a path, got {file!r}")
    expect = {}
    for key in DEMO_KEYS[1:]:
        if key in table:
            value = table[key]
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                    math.isfinite(value) and value >= 0):
                raise PresetError(f"{source}: demo.{key} must be a number >= 0, got {value!r}")
            expect[key] = float(value)
    return file, expect
