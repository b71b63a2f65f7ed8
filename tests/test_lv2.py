"""The LV2 plugin (engine/adapters/plugin/lv2.c + lv2_ttl.py), with a stand-in core.

The core: engine/adapters/plugin/stub_core.c (the shared stand-in: a sine per note; its
own parameter table: level, tuning_cents, release_s), compiled here with lv2.c into a
bundle in a tmp dir (lv2_ttl.build_lv2), then:

* build: the .so needs only libc/libm (no libpython), exports only lv2_descriptor, and
  ``build_lv2`` without a C compiler is one UndertoneError line; everything run() can
  reach (objdump call graph, up to the core's ut_* entry points) calls no library
  function but memset/memcpy/memmove (no allocation, lock or print);
* metadata, through lilv's own tools (lv2ls / lv2info with LV2_PATH = the tmp dir): one
  plugin per preset, ports = events_in, out_l, out_r, then one control port per
  parameter (symbol, name, range, default = the preset's value); lv2_validate
  (sord_validate, Debian sordi) finds no error when it is installed;
* offline, a host written here with ctypes (the plugin's descriptor, urid:map, options,
  atom sequences, the state interface): the plugin's output equals the core driven
  directly (the same objects as a shared library, called through ctypes) with the same
  events at the same sample offsets -- MIDI at its frame, patch:Set at its frame,
  a changed control port at offset 0 of its block -- bit for bit, also when a block is
  cut into chunks; an unbaked sample rate or a host without urid:map is refused at
  instantiate; two instances run interleaved equal each run alone; a state saved
  (state:interface) and restored into a fresh instance renders the same samples;
* the same round trip through lilv itself (liblilv-0 by ctypes: lilv_state_new_from_instance,
  lilv_state_save to a directory, lilv_state_new_from_file, lilv_state_restore): this is
  how Ardour/Carla-style hosts and jalv keep state. jalv's console build cannot save a
  state, but loads one (``jalv -l DIR``): the live test plays a state saved by lilv;
* live: jalv (console) runs the plugin as a JACK client (dummy server); JACK's
  jack_midiseq plays notes into its events_in, jack_rec records out_l/out_r, and
  jack_simple_client runs beside it: every note is at pitch (+-5 cents), and the xruns
  the server log blames on jalv stay within tests/test_realtime_jack.py's margin of the
  C client's.

STUB-SPECIFIC assertions (marked so in the code, in tests named *_STUB or commented; to be
replaced by comparisons with the engine when the real core lands): a note is a steady
sine at the note's pitch (the +-5 cents check on the whole sustained note), amplitude
level * velocity / 127, "level" a plain gain from the event's sample on, "tuning_cents"
a pitch offset, left == right. The generic tests use the core's table, whatever it is
(its first parameters, at fractions of their ranges), and hold for any core.
"""

from __future__ import annotations

import ctypes as C
import json
import os
import re
import shutil
import struct
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from undertone.engine.adapters.plugin import lv2_ttl
from undertone.engine.errors import UndertoneError
from undertone.engine.model.params import PARAMS
from undertone.engine.studies import analysis as A

from rt_tools.jackd import CReference, JackServer, jack_env, stop_process, SAMPLE_RATE, PERIOD
from test_realtime_jack import XRUN_FLOOR, xrun_margin

ROOT = Path(__file__).resolve().parent.parent
PLUGIN_DIR = ROOT / "engine" / "adapters" / "plugin"
SHARED_STUB = PLUGIN_DIR / "stub_core.c"
REQUIRE_JACK = os.environ.get("UNDERTONE_REQUIRE_JACK", "") not in ("", "0")

RATE = 48000.0
BLOCK = 128
PITCH_CENTS = 5.0
LIVE_WINDOW_S = 20.0
LOOP = 48000                            # jack_midiseq loop: 1 s
LIVE_NOTES = ((0, 57, 18000), (24000, 76, 18000))   # (start, key, length) in the loop
JALV_CLIENT = "ut_lv2"

# --- the ctypes view of the LV2 ABI --------------------------------------------------------------
URI_MAP = "http://lv2plug.in/ns/ext/urid#map"
URI_UNMAP = "http://lv2plug.in/ns/ext/urid#unmap"
URI_OPTIONS = "http://lv2plug.in/ns/ext/options#options"
ATOM = "http://lv2plug.in/ns/ext/atom#"
STATE_INTERFACE = "http://lv2plug.in/ns/ext/state#interface"
MIDI_EVENT = "http://lv2plug.in/ns/ext/midi#MidiEvent"
PATCH = "http://lv2plug.in/ns/ext/patch#"
MAX_BLOCK_LENGTH = "http://lv2plug.in/ns/ext/buf-size#maxBlockLength"

INSTANTIATE = C.CFUNCTYPE(C.c_void_p, C.c_void_p, C.c_double, C.c_char_p, C.c_void_p)
CONNECT = C.CFUNCTYPE(None, C.c_void_p, C.c_uint32, C.c_void_p)
HANDLE_FN = C.CFUNCTYPE(None, C.c_void_p)
RUN = C.CFUNCTYPE(None, C.c_void_p, C.c_uint32)
EXT = C.CFUNCTYPE(C.c_void_p, C.c_char_p)
MAP_FN = C.CFUNCTYPE(C.c_uint32, C.c_void_p, C.c_char_p)
UNMAP_FN = C.CFUNCTYPE(C.c_void_p, C.c_void_p, C.c_uint32)
STORE_FN = C.CFUNCTYPE(C.c_int, C.c_void_p, C.c_uint32, C.c_void_p, C.c_size_t, C.c_uint32,
                       C.c_uint32)
RETRIEVE_FN = C.CFUNCTYPE(C.c_void_p, C.c_void_p, C.c_uint32, C.POINTER(C.c_size_t),
                          C.POINTER(C.c_uint32), C.POINTER(C.c_uint32))
SAVE_FN = C.CFUNCTYPE(C.c_int, C.c_void_p, STORE_FN, C.c_void_p, C.c_uint32, C.c_void_p)
RESTORE_FN = C.CFUNCTYPE(C.c_int, C.c_void_p, RETRIEVE_FN, C.c_void_p, C.c_uint32, C.c_void_p)


class Descriptor(C.Structure):
    _fields_ = [("URI", C.c_char_p), ("instantiate", INSTANTIATE), ("connect_port", CONNECT),
                ("activate", HANDLE_FN), ("run", RUN), ("deactivate", HANDLE_FN),
                ("cleanup", HANDLE_FN), ("extension_data", EXT)]


class Feature(C.Structure):
    _fields_ = [("URI", C.c_char_p), ("data", C.c_void_p)]


class UridMap(C.Structure):
    _fields_ = [("handle", C.c_void_p), ("map", MAP_FN)]


class UridUnmap(C.Structure):
    _fields_ = [("handle", C.c_void_p), ("unmap", UNMAP_FN)]


class Option(C.Structure):
    _fields_ = [("context", C.c_int), ("subject", C.c_uint32), ("key", C.c_uint32),
                ("size", C.c_uint32), ("type", C.c_uint32), ("value", C.c_void_p)]


class StateInterface(C.Structure):
    _fields_ = [("save", SAVE_FN), ("restore", RESTORE_FN)]


class Urids:
    """A host's urid:map / urid:unmap (Python dicts behind C callbacks)."""

    def __init__(self):
        self.ids: dict[str, int] = {}
        self.uris: dict[int, C.Array] = {}
        self._map_cb = MAP_FN(lambda _h, uri: self.map(uri.decode()))
        self._unmap_cb = UNMAP_FN(lambda _h, urid: C.addressof(self.uris[urid])
                                  if urid in self.uris else None)
        self.map_struct = UridMap(None, self._map_cb)
        self.unmap_struct = UridUnmap(None, self._unmap_cb)

    def map(self, uri: str) -> int:
        if uri not in self.ids:
            self.ids[uri] = len(self.ids) + 1
            self.uris[self.ids[uri]] = C.create_string_buffer(uri.encode())
        return self.ids[uri]

    def unmap(self, urid: int) -> str:
        return self.uris[urid].value.decode()


def _pad8(n: int) -> int:
    return (n + 7) & ~7


class Sequence:
    """An atom:Sequence input buffer the host writes before each run."""

    CAPACITY = 1 << 16

    def __init__(self, urids: Urids):
        self.u = urids
        self.buf = C.create_string_buffer(self.CAPACITY)

    def write(self, events):
        """events: [(frame, kind, payload)], kind "midi" (bytes) or "set" ((key, value, type))."""
        body = bytearray()
        for frame, kind, payload in sorted(events, key=lambda e: e[0]):
            if kind == "midi":
                atom_type, data = self.u.map(MIDI_EVENT), bytes(payload)
            else:
                key, value, vtype = payload
                prop = struct.pack("<IIIII", self.u.map(PATCH + "property"), 0, 4,
                                   self.u.map(ATOM + "URID"), self.u.map(lv2_ttl.PARAM_PREFIX + key))
                prop += b"\0" * (_pad8(len(prop)) - len(prop))
                if vtype == "Double":
                    val = struct.pack("<d", value)
                elif vtype == "Int":
                    val = struct.pack("<i", int(value))
                else:
                    val = struct.pack("<f", value)
                vprop = struct.pack("<IIII", self.u.map(PATCH + "value"), 0, len(val),
                                    self.u.map(ATOM + vtype)) + val
                vprop += b"\0" * (_pad8(len(vprop)) - len(vprop))
                data = struct.pack("<II", 0, self.u.map(PATCH + "Set")) + prop + vprop
                atom_type = self.u.map(ATOM + "Object")
            ev = struct.pack("<qII", frame, len(data), atom_type) + data
            body += ev + b"\0" * (_pad8(len(ev)) - len(ev))
        head = struct.pack("<IIII", 8 + len(body), self.u.map(ATOM + "Sequence"), 0, 0)
        raw = head + bytes(body)
        assert len(raw) <= self.CAPACITY
        C.memmove(self.buf, raw, len(raw))


class Plugin:
    """One plugin instance driven the way a host drives it (ports, run, state)."""

    def __init__(self, descriptor_ptr, handle, urids: Urids, n_params: int, owner=None):
        self.d = C.cast(descriptor_ptr, C.POINTER(Descriptor)).contents
        self.h = handle
        self.u = urids
        self.owner = owner               # keeps the library / lilv instance alive
        self.n = n_params
        self.seq = Sequence(urids)
        self.out = np.zeros((2, 8192), dtype=np.float32)
        self.controls = np.zeros(max(n_params, 1), dtype=np.float32)
        self.d.connect_port(self.h, 0, C.addressof(self.seq.buf))
        for c in range(2):
            self.d.connect_port(self.h, 1 + c, self.out[c].ctypes.data)
        for i in range(n_params):
            self.d.connect_port(self.h, lv2_ttl.FIRST_PARAM_PORT + i,
                                self.controls.ctypes.data + 4 * i)
        self.active = False

    def activate(self):
        self.d.activate(self.h)
        self.active = True

    def deactivate(self):
        self.d.deactivate(self.h)
        self.active = False

    def run(self, frames, events=()):
        self.seq.write(events)
        self.d.run(self.h, frames)
        return self.out[:, :frames].copy()

    def state_interface(self):
        ptr = self.d.extension_data(STATE_INTERFACE.encode())
        assert ptr, "no state:interface"
        return C.cast(ptr, C.POINTER(StateInterface)).contents

    def save(self) -> dict:
        """{key uri: (bytes, type uri, flags)} as the plugin stores them."""
        stored = {}

        def store(_h, key, value, size, vtype, flags):
            stored[self.u.unmap(key)] = (C.string_at(value, size), self.u.unmap(vtype), flags)
            return 0

        cb = STORE_FN(store)
        assert self.state_interface().save(self.h, cb, None, 0, None) == 0
        return stored

    def restore(self, stored: dict):
        keep = {}

        def retrieve(_h, key, size, vtype, flags):
            uri = self.u.unmap(key)
            if uri not in stored:
                return None
            data, t, f = stored[uri]
            keep[uri] = C.create_string_buffer(data, len(data))
            size[0], vtype[0], flags[0] = len(data), self.u.map(t), f
            return C.addressof(keep[uri])

        cb = RETRIEVE_FN(retrieve)
        assert self.state_interface().restore(self.h, cb, None, 0, None) == 0

    def close(self):
        if self.active:
            self.deactivate()
        if self.h:
            self.d.cleanup(self.h)
            self.h = None


class Lib:
    """The bundle's .so, loaded as a host does (dlopen, lv2_descriptor)."""

    def __init__(self, so: Path):
        self.lib = C.CDLL(str(so))
        self.lib.lv2_descriptor.restype = C.c_void_p
        self.lib.lv2_descriptor.argtypes = [C.c_uint32]

    def descriptors(self) -> dict:
        out, i = {}, 0
        while True:
            p = self.lib.lv2_descriptor(i)
            if not p:
                return out
            out[C.cast(p, C.POINTER(Descriptor)).contents.URI.decode()] = p
            i += 1

    def instantiate(self, uri, n_params, *, rate=RATE, max_block=None, urids=None,
                    with_map=True):
        urids = urids or Urids()
        ptr = self.descriptors()[uri]
        d = C.cast(ptr, C.POINTER(Descriptor)).contents
        keep = [urids]
        feats = [Feature(URI_MAP.encode(), C.addressof(urids.map_struct))] if with_map else []
        if max_block is not None:
            value = C.c_int32(max_block)
            opts = (Option * 2)(Option(0, 0, urids.map(MAX_BLOCK_LENGTH), 4,
                                       urids.map(ATOM + "Int"), C.addressof(value)),
                                Option(0, 0, 0, 0, 0, None))
            keep += [value, opts]
            feats.append(Feature(URI_OPTIONS.encode(), C.addressof(opts)))
        arr = (C.POINTER(Feature) * (len(feats) + 1))(*[C.pointer(f) for f in feats], None)
        keep += [feats, arr]
        h = d.instantiate(ptr, rate, b"/nonexistent/", C.addressof(arr))
        if not h:
            return None
        p = Plugin(ptr, h, urids, n_params, owner=(self, keep))
        return p


class Core:
    """The same core objects as a shared library, driven directly (the reference)."""

    def __init__(self, so: Path):
        L = self.lib = C.CDLL(str(so))
        L.ut_create.restype = C.c_void_p
        L.ut_create.argtypes = [C.c_int]
        L.ut_activate.argtypes = [C.c_void_p, C.c_double, C.c_int]
        L.ut_event_midi.argtypes = [C.c_void_p, C.c_int, C.c_char_p, C.c_int]
        L.ut_event_param.argtypes = [C.c_void_p, C.c_int, C.c_int, C.c_double]
        L.ut_process.argtypes = [C.c_void_p, C.c_int, C.c_void_p, C.c_void_p]
        L.ut_set_param.argtypes = [C.c_void_p, C.c_int, C.c_double]
        L.ut_get_param.restype = C.c_double
        L.ut_get_param.argtypes = [C.c_void_p, C.c_int]
        L.ut_destroy.argtypes = [C.c_void_p]


class Reference:
    def __init__(self, core: Core, preset: int, max_block: int, rate=RATE):
        self.L = core.lib
        self.c = self.L.ut_create(preset)
        assert self.L.ut_activate(self.c, rate, max_block) == 0
        self.max_block = max_block
        self.out = np.zeros((2, 8192), dtype=np.float32)

    def run(self, frames, queued):
        """queued: [(frame, kind, payload)] in the order the plugin queues them."""
        start = 0
        res = np.zeros((2, frames), dtype=np.float32)
        while start < frames:
            n = min(self.max_block, frames - start)
            last = start + n == frames
            for f, kind, payload in queued:
                if not (start <= f < start + n or (last and f >= start + n)):
                    continue
                off = min(f - start, n - 1)
                if kind == "midi":
                    self.L.ut_event_midi(self.c, off, bytes(payload), len(payload))
                else:
                    self.L.ut_event_param(self.c, off, payload[0], payload[1])
            self.L.ut_process(self.c, n, self.out[0].ctypes.data, self.out[1].ctypes.data)
            res[:, start:start + n] = self.out[:, :n]
            start += n
        return res

    def close(self):
        self.L.ut_destroy(self.c)


# --- building -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def build(tmp_path_factory):
    cc = shutil.which(os.environ.get("CC") or "cc")
    if cc is None:
        pytest.skip("no C compiler")
    if not SHARED_STUB.exists():
        pytest.skip(f"the stand-in core {SHARED_STUB.relative_to(ROOT)} is not there")
    tmp = tmp_path_factory.mktemp("lv2")
    src = SHARED_STUB
    obj = tmp / "core.o"
    subprocess.run([cc, "-std=c11", "-O2", "-fPIC", f"-I{PLUGIN_DIR}", "-c",
                    str(src), "-o", str(obj)], check=True)
    t0 = time.monotonic()
    bundle = lv2_ttl.build_lv2([obj], tmp / "lv2")
    seconds = time.monotonic() - t0
    core_so = tmp / "libcore.so"
    subprocess.run([cc, "-shared", str(obj), "-o", str(core_so), "-lm"], check=True)
    tables = json.loads((bundle / "tables.json").read_text())
    print(f"\n[lv2] stand-in core {src.relative_to(ROOT)}; bundle {bundle} built in "
          f"{seconds:.2f} s; presets {[p['name'] for p in tables['presets']]}")
    return {"bundle": bundle, "so": bundle / "undertone.so", "core_so": core_so,
            "tables": tables, "stub": src, "seconds": seconds, "tmp": tmp}


def _lv2_env(build):
    env = jack_env()
    env["LV2_PATH"] = str(build["bundle"].parent)
    return env


def _uri(name):
    return lv2_ttl.plugin_prefix("undertone") + name


def _param_index(build, key):
    return [p["key"] for p in build["tables"]["params"]].index(key)


# --- build ----------------------------------------------------------------------------------------
def test_shared_object_needs_no_python_and_exports_only_the_descriptor(build):
    needed = re.findall(r"\(NEEDED\).*\[(.+?)\]",
                        subprocess.run(["readelf", "-d", str(build["so"])], capture_output=True,
                                       text=True, check=True).stdout)
    assert needed and all(re.match(r"lib(c|m|pthread)\.so|ld-linux", n) for n in needed), needed
    assert not any("python" in n for n in needed)
    syms = subprocess.run(["nm", "-D", "--defined-only", str(build["so"])], capture_output=True,
                          text=True, check=True).stdout.split()
    assert [s for s in syms if not re.match(r"^[0-9a-f]+$|^[A-Za-z]$", s)] == ["lv2_descriptor"]
    assert build["seconds"] < 60


def _call_graph(so: Path) -> dict:
    """function -> the functions it calls or tail-jumps to (objdump of the .so)."""
    text = subprocess.run(["objdump", "-d", "--no-show-raw-insn", str(so)], capture_output=True,
                          text=True, check=True).stdout
    graph, current = {}, None
    for line in text.splitlines():
        m = re.match(r"^[0-9a-f]+ <([^>]+)>:$", line)
        if m:
            current = m.group(1)
            graph[current] = set()
            continue
        m = re.search(r"\s(call|jmp)\w*\s+[0-9a-f]+ <([^>+]+)>$", line)
        if current and m and m.group(2) != current:
            graph[current].add(m.group(2))
    return graph


def test_run_calls_no_allocator_lock_or_print(build):
    """Everything lv2.c's run() can reach, up to the core's entry points (ut_*: the core's
    own promise), calls no library function but memset/memcpy/memmove: no malloc/free,
    no locks, no stdio, no logging."""
    if shutil.which("objdump") is None:
        pytest.skip("objdump is not installed (binutils)")
    graph = _call_graph(build["so"])
    assert "run" in graph, "run() not found in the .so's symbols"
    seen, todo, leaves = set(), ["run"], set()
    while todo:
        f = todo.pop()
        if f in seen:
            continue
        seen.add(f)
        for g in graph.get(f, ()):
            if g.startswith("ut_"):
                leaves.add(g)
            elif g.endswith("@plt") or g not in graph:
                leaves.add(g)
            else:
                todo.append(g)
    libc = {g.split("@")[0] for g in leaves if not g.startswith("ut_")}
    assert libc <= {"memset", "memcpy", "memmove"}, libc
    assert {g for g in leaves if g.startswith("ut_")} <= {"ut_event_midi", "ut_event_param",
                                                          "ut_process"}
    print(f"\n[lv2] run() reaches {sorted(seen)}; leaves {sorted(leaves)}")


def test_no_compiler_is_one_clear_error(monkeypatch, tmp_path):
    monkeypatch.setenv("CC", "/nonexistent/cc")
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(UndertoneError) as exc:
        lv2_ttl.build_lv2([tmp_path / "core.o"], tmp_path / "out")
    msg = str(exc.value)
    assert "C compiler" in msg and "\n" not in msg


def test_check_tables_names_a_core_that_is_not_params(build):
    """The TTL comes from the core's own tables; the real core is baked from PARAMS, and
    check_tables says where a core disagrees (the stub has its own table: it must)."""
    from_params = {"params": [{"id": p.id, "key": p.key, "name": p.name, "unit": p.unit,
                               "min": p.min, "max": p.max, "default": p.default}
                              for p in PARAMS]}
    assert lv2_ttl.check_tables(from_params) == []
    from_params["params"][0]["max"] += 1.0
    assert lv2_ttl.check_tables(from_params) == [
        f"{PARAMS[0].key}.max: core {PARAMS[0].max + 1.0!r}, PARAMS {PARAMS[0].max!r}"]
    problems = lv2_ttl.check_tables(build["tables"])
    # STUB-SPECIFIC: the stand-in's table is not PARAMS (the real core's must give [])
    assert f"{build['tables']['params'][0]['key']}: in the core, not in PARAMS" in problems


# --- metadata, through lilv -----------------------------------------------------------------------
def _lv2info(build, uri):
    if shutil.which("lv2info") is None:
        pytest.skip("lv2info is not installed (Debian: lilv-utils)")
    r = subprocess.run(["lv2info", uri], capture_output=True, text=True, env=_lv2_env(build),
                       timeout=30)
    assert r.returncode == 0, r.stderr
    ports = {}
    parts = re.split(r"\n\s*Port (\d+):\n", r.stdout)
    for idx, body in zip(parts[1::2], parts[2::2]):
        fields = dict(re.findall(r"^\s*(Symbol|Name|Minimum|Maximum|Default|Designation):\s*(.+)$",
                                 body, re.M))
        fields["types"] = re.findall(r"#(\w+)$", body, re.M)
        ports[int(idx)] = fields
    return r.stdout, ports


def test_lv2ls_lists_one_plugin_per_preset(build):
    if shutil.which("lv2ls") is None:
        pytest.skip("lv2ls is not installed (Debian: lilv-utils)")
    r = subprocess.run(["lv2ls"], capture_output=True, text=True, env=_lv2_env(build), timeout=30)
    assert r.returncode == 0, r.stderr
    want = sorted(_uri(p["name"]) for p in build["tables"]["presets"])
    assert sorted(r.stdout.split()) == want


def test_lv2info_ports_are_the_parameter_table(build):
    tables = build["tables"]
    for pre in tables["presets"]:
        text, ports = _lv2info(build, _uri(pre["name"]))
        assert "InstrumentPlugin" in open(build["bundle"] / "undertone.ttl").read()
        assert "http://lv2plug.in/ns/ext/urid#map" in text.split("Required Features:")[1].split("\n")[0]
        assert "state#interface" in text
        assert ports[0]["Symbol"] == "events_in" and "AtomPort" in ports[0]["types"]
        assert "InputPort" in ports[0]["types"] and ports[0]["Designation"].endswith("#control")
        for i, sym in ((1, "out_l"), (2, "out_r")):
            assert ports[i]["Symbol"] == sym
            assert {"AudioPort", "OutputPort"} <= set(ports[i]["types"])
        assert len(ports) == lv2_ttl.FIRST_PARAM_PORT + len(tables["params"])
        for i, (p, value) in enumerate(zip(tables["params"], pre["values"])):
            port = ports[lv2_ttl.FIRST_PARAM_PORT + i]
            assert {"ControlPort", "InputPort"} <= set(port["types"])
            assert port["Symbol"] == p["key"] and port["Name"] == p["name"]
            assert float(port["Minimum"]) == pytest.approx(p["min"], abs=1e-6)
            assert float(port["Maximum"]) == pytest.approx(p["max"], abs=1e-6)
            assert float(port["Default"]) == pytest.approx(value, abs=1e-6)
    ttl = (build["bundle"] / "undertone.ttl").read_text()
    for p in tables["params"]:
        port = re.search(r'lv2:symbol "%s"(.*?)\n    \]' % p["key"], ttl, re.S).group(1)
        if p["unit"] in lv2_ttl.KNOWN_UNITS:
            assert f"units:unit {lv2_ttl.KNOWN_UNITS[p['unit']]}" in port, p
        elif p["unit"]:
            assert f'units:symbol "{p["unit"]}"' in port, p
        else:
            assert "units:" not in port, p


def test_lv2_validate(build):
    if shutil.which("lv2_validate") is None or shutil.which("sord_validate") is None:
        pytest.skip("lv2_validate / sord_validate not installed (Debian: lv2-dev, sordi)")
    b = build["bundle"]
    r = subprocess.run(["lv2_validate", str(b / "manifest.ttl"), str(b / "undertone.ttl")],
                       capture_output=True, text=True, timeout=120)
    out = r.stdout + r.stderr
    assert "Found 0 errors" in out, "\n".join(ln for ln in out.splitlines()
                                            if not ln.startswith("Skipping"))
    assert not [ln for ln in out.splitlines() if "undertone" in ln and "arning" in ln]


# --- offline, a ctypes host -----------------------------------------------------------------------
def _at(build, index, fraction):
    """(key, value) of the core's parameter `index` at `fraction` of its range (a float32)."""
    p = build["tables"]["params"][index % len(build["tables"]["params"])]
    return p["key"], float(np.float32(p["min"] + fraction * (p["max"] - p["min"])))


def _schedule(build):
    """(block, frame-in-block, kind, payload) over 40 blocks: notes, controllers, pitch
    bends, patch:Set (sample-accurate parameters, as Float, Double and Int atoms) and
    control-port moves (per block), on the core's first two parameters."""
    s = []
    for b, key in enumerate((55, 62, 67, 71)):
        s.append((b * 8, 17 + 13 * b, "midi", (0x90, key, 90)))
        s.append((b * 8 + 1, 3, "midi", (0xB0, 1, 40 + 10 * b)))
        s.append((b * 8 + 2, 100 - b, "set", (*_at(build, 0, 0.2 + 0.1 * b), "Float")))
        s.append((b * 8 + 3, 64, "set", (*_at(build, 1, 0.3 + 0.1 * b), "Double")))
        s.append((b * 8 + 3, 90, "midi", (0xE0, 0, 64 + 8 * b)))
        s.append((b * 8 + 4, 0, "port", _at(build, 0, 0.9 - 0.1 * b)))
        s.append((b * 8 + 5, 127, "set", (_at(build, 1, 0.5)[0], 0.75, "Int")))
        s.append((b * 8 + 7, 5, "midi", (0x80, key, 0)))
    s.append((33, 0, "midi", (0xB0, 120, 0)))
    s.append((34, 127, "midi", (0x90, 60, 127)))
    s.append((35, 11, "port", _at(build, 1, 0.7)))
    return s


def _play(build, plugin, ref, schedule, blocks=40, frames=BLOCK, controls=None):
    """Run both the plugin and the reference core; return (plugin out, reference out)."""
    tables = build["tables"]
    ids = {p["key"]: p["id"] for p in tables["params"]}
    outs, refs = [], []
    for b in range(blocks):
        ev, queued = [], []
        for bb, f, kind, payload in schedule:
            if bb != b:
                continue
            if kind == "port":
                plugin.controls[_param_index(build, payload[0])] = payload[1]
            elif kind == "midi":
                ev.append((f, "midi", payload))
            else:
                ev.append((f, "set", payload))
        if ref is not None:
            # what the plugin must queue: changed ports at offset 0, then the sequence
            for i, p in enumerate(tables["params"]):
                v = float(plugin.controls[i])
                if controls[i] != v:
                    controls[i] = v
                    queued.append((0, "param", (p["id"], v)))
            for f, kind, payload in sorted(ev, key=lambda e: e[0]):
                if kind == "midi":
                    queued.append((f, "midi", bytes(payload)))
                else:
                    key, value, vtype = payload
                    v = {"Float": float(np.float32(value)), "Int": float(int(value))}.get(
                        vtype, float(value))
                    queued.append((f, "param", (ids[key], v)))
            refs.append(ref.run(frames, queued))
        outs.append(plugin.run(frames, ev))
    out = np.concatenate(outs, axis=1)
    return out, (np.concatenate(refs, axis=1) if ref is not None else None)


def _fresh(build, lib, preset=0, max_block=None):
    tables = build["tables"]
    p = lib.instantiate(_uri(tables["presets"][preset]["name"]), len(tables["params"]),
                        max_block=max_block)
    assert p is not None
    p.controls[:] = np.array(tables["presets"][preset]["values"], dtype=np.float32)
    return p


def test_instantiate_refuses_an_unbaked_rate_and_a_host_without_urid_map(build):
    lib = Lib(build["so"])
    uri, n = _uri(build["tables"]["presets"][0]["name"]), len(build["tables"]["params"])
    unbaked = next(r for r in (22050.0, 32000.0, 12345.0) if r not in build["tables"]["rates"])
    assert lib.instantiate(uri, n, rate=unbaked) is None
    assert lib.instantiate(uri, n, with_map=False) is None
    for rate in build["tables"]["rates"]:
        p = lib.instantiate(uri, n, rate=float(rate))
        assert p is not None
        p.close()


@pytest.mark.parametrize("max_block,frames", [(None, BLOCK), (100, BLOCK), (BLOCK, 37)])
def test_events_reach_the_core_at_their_sample(build, max_block, frames):
    """MIDI and patch:Set at their frame, a changed port at offset 0 of its block: the
    plugin's output is the core's, driven directly with those offsets, bit for bit
    (also with blocks cut into chunks: host block 128 > maxBlockLength 100)."""
    lib, core = Lib(build["so"]), Core(build["core_so"])
    tables = build["tables"]
    plugin = _fresh(build, lib, max_block=max_block)
    plugin.activate()
    ref = Reference(core, 0, max_block or 8192)
    # the first run sees every port at the preset's value (as a float, as a host keeps
    # it): the plugin treats a port at the current value to float precision as no change
    controls = [float(np.float32(v)) for v in tables["presets"][0]["values"]]
    sched = [(b, f % frames, k, p) for b, f, k, p in _schedule(build)]
    out, want = _play(build, plugin, ref, sched, frames=frames, controls=controls)
    plugin.close()
    ref.close()
    assert np.abs(want).max() > 0.01
    np.testing.assert_array_equal(out, want)


def test_patch_set_is_sample_accurate_STUB(build):
    """STUB-SPECIFIC (the stub's "level" is the amplitude of a full-velocity note, from
    the event's sample on): a patch:Set of level at frame 77 changes the output exactly
    there; a port change applies from the block's first sample."""
    lib = Lib(build["so"])
    plugin = _fresh(build, lib)
    plugin.activate()
    plugin.run(BLOCK, [(0, "midi", (0x90, 69, 127))])
    ref = plugin.run(BLOCK)[0]
    plugin.close()
    plugin = _fresh(build, lib)
    plugin.activate()
    plugin.run(BLOCK, [(0, "midi", (0x90, 69, 127))])
    a = plugin.run(BLOCK, [(77, "set", ("level", 0.025, "Float"))])[0]
    plugin.controls[_param_index(build, "level")] = 0.5
    b = plugin.run(BLOCK)[0]
    plugin.close()
    np.testing.assert_array_equal(a[:77], ref[:77])
    assert 0.2 < np.abs(a[:77]).max() <= 0.25
    np.testing.assert_allclose(a[77:], ref[77:] * 0.1, atol=2e-7)
    assert 0.4 < np.abs(b).max() <= 0.5


def test_two_instances_are_independent(build):
    """Two instances run interleaved, each with its own notes and parameter moves, equal
    the same two run alone (one at a time), sample for sample."""
    lib = Lib(build["so"])
    s1 = _schedule(build)
    s2 = [(b, (f * 7 + 3) % BLOCK, k,
           (p[0], p[1] + 2, p[2]) if k == "midi" and p[0] & 0xF0 in (0x80, 0x90) else p)
          for b, f, k, p in s1 if b % 3 != 1]
    alone = []
    for s in (s1, s2):
        p = _fresh(build, lib)
        p.activate()
        alone.append(_play(build, p, None, s)[0])
        p.close()
    a, b = _fresh(build, lib), _fresh(build, lib)
    a.activate()
    b.activate()
    outs = [[], []]
    for blk in range(40):
        for k, (p, s) in enumerate(((a, s1), (b, s2))):
            outs[k].append(_play(build, p, None, [(0, f, kk, pp) for bb, f, kk, pp in s
                                                  if bb == blk], blocks=1)[0])
    a.close()
    b.close()
    np.testing.assert_array_equal(np.concatenate(outs[0], axis=1), alone[0])
    np.testing.assert_array_equal(np.concatenate(outs[1], axis=1), alone[1])
    assert not np.array_equal(alone[0], alone[1])


NOTES = [(0, 3, "midi", (0x90, 64, 100)), (3, 50, "midi", (0x90, 71, 80)),
         (9, 20, "midi", (0x80, 64, 0)), (14, 64, "midi", (0x80, 71, 0))]
MOVED_FRACTIONS = (0.375, 0.75, 0.125)    # the core's first three parameters


def _moved(build):
    return dict(_at(build, i, f) for i, f in enumerate(MOVED_FRACTIONS))


def _move_params(build, plugin, moved):
    """The first parameter by patch:Set, the others by port; play a bit (then save)."""
    (k0, v0), *rest = moved.items()
    plugin.run(BLOCK, [(5, "set", (k0, v0, "Double")), (9, "midi", (0x90, 60, 100))])
    for k, v in rest:
        plugin.controls[_param_index(build, k)] = v
    for _ in range(5):
        plugin.run(BLOCK)


def test_state_round_trip_renders_the_same_samples(build):
    """save() after moving parameters; restore() into a fresh instance: the same MIDI then
    renders the same samples as the saved instance (reset by deactivate/activate)."""
    lib = Lib(build["so"])
    tables = build["tables"]
    moved = _moved(build)
    a = _fresh(build, lib)
    a.activate()
    _move_params(build, a, moved)
    stored = a.save()
    keys = {lv2_ttl.STATE_PRESET, lv2_ttl.STATE_TOML} | {
        lv2_ttl.PARAM_PREFIX + p["key"] for p in tables["params"]}
    assert set(stored) == keys
    assert stored[lv2_ttl.STATE_PRESET][0] == tables["presets"][0]["name"].encode() + b"\0"
    assert stored[lv2_ttl.STATE_TOML][0] == tables["presets"][0]["toml"].encode() + b"\0"
    assert stored[lv2_ttl.STATE_PRESET][1] == ATOM + "String"
    for key, value in moved.items():
        data, vtype, flags = stored[lv2_ttl.PARAM_PREFIX + key]
        assert vtype == ATOM + "Double" and flags & 3 == 3     # POD, portable
        assert struct.unpack("<d", data)[0] == value

    b = _fresh(build, lib)          # ports at the preset's values, as a host leaves them
    b.restore(stored)
    b.activate()
    a.deactivate()
    a.activate()
    out_a = _play(build, a, None, NOTES, blocks=20)[0]
    out_b = _play(build, b, None, NOTES, blocks=20)[0]
    c = _fresh(build, lib)          # no state: must differ (the state did something)
    c.activate()
    out_c = _play(build, c, None, NOTES, blocks=20)[0]
    for p in (a, b, c):
        p.close()
    assert np.abs(out_a).max() > 0.01
    np.testing.assert_array_equal(out_b, out_a)
    assert not np.array_equal(out_c, out_a)


# --- state through lilv ---------------------------------------------------------------------------
class Lilv:
    """The few lilv calls a host makes to save and load a plugin's state (liblilv-0, ctypes)."""

    GET_VALUE = C.CFUNCTYPE(C.c_void_p, C.c_char_p, C.c_void_p, C.POINTER(C.c_uint32),
                            C.POINTER(C.c_uint32))
    SET_VALUE = C.CFUNCTYPE(None, C.c_char_p, C.c_void_p, C.c_void_p, C.c_uint32, C.c_uint32)

    def __init__(self, bundle: Path, urids: Urids):
        try:
            L = self.L = C.CDLL("liblilv-0.so.0")
        except OSError:
            pytest.skip("liblilv-0 is not installed (Debian: liblilv-0-0, with lilv-utils)")
        vp = C.c_void_p
        for name, res, args in (
                ("lilv_world_new", vp, []), ("lilv_world_free", None, [vp]),
                ("lilv_new_uri", vp, [vp, C.c_char_p]),
                ("lilv_new_file_uri", vp, [vp, C.c_char_p, C.c_char_p]),
                ("lilv_node_free", None, [vp]),
                ("lilv_world_load_bundle", None, [vp, vp]),
                ("lilv_world_get_all_plugins", vp, [vp]),
                ("lilv_plugins_get_by_uri", vp, [vp, vp]),
                ("lilv_plugin_instantiate", vp, [vp, C.c_double, vp]),
                ("lilv_instance_free", None, [vp]),
                ("lilv_state_new_from_instance", vp,
                 [vp, vp, vp, C.c_char_p, C.c_char_p, C.c_char_p, C.c_char_p, self.GET_VALUE,
                  vp, C.c_uint32, vp]),
                ("lilv_state_save", C.c_int,
                 [vp, vp, vp, vp, C.c_char_p, C.c_char_p, C.c_char_p]),
                ("lilv_state_new_from_file", vp, [vp, vp, vp, C.c_char_p]),
                ("lilv_state_restore", None, [vp, vp, self.SET_VALUE, vp, C.c_uint32, vp]),
                ("lilv_state_get_plugin_uri", vp, [vp]),
                ("lilv_node_as_uri", C.c_char_p, [vp]),
                ("lilv_state_free", None, [vp])):
            f = getattr(L, name)
            f.restype, f.argtypes = res, args
        self.u = urids
        self.world = L.lilv_world_new()
        node = L.lilv_new_file_uri(self.world, None, (str(bundle) + "/").encode())
        L.lilv_world_load_bundle(self.world, node)
        L.lilv_node_free(node)
        self.features = (C.POINTER(Feature) * 3)(
            C.pointer(Feature(URI_MAP.encode(), C.addressof(urids.map_struct))),
            C.pointer(Feature(URI_UNMAP.encode(), C.addressof(urids.unmap_struct))), None)

    def instantiate(self, uri: str, n_params: int) -> Plugin:
        L = self.L
        node = L.lilv_new_uri(self.world, uri.encode())
        plugin = L.lilv_plugins_get_by_uri(L.lilv_world_get_all_plugins(self.world), node)
        L.lilv_node_free(node)
        assert plugin, uri
        inst = L.lilv_plugin_instantiate(plugin, RATE, C.addressof(self.features))
        assert inst
        # LilvInstance: {const LV2_Descriptor* lv2_descriptor; LV2_Handle lv2_handle; ...}
        desc, handle = C.cast(inst, C.POINTER(C.c_void_p * 2)).contents
        p = Plugin(desc, handle, self.u, n_params, owner=self)
        p.lilv_plugin, p.lilv_instance = plugin, inst
        return p

    def save(self, p: Plugin, symbols: list[str], directory: Path) -> None:
        """What a host does: the plugin's state + its control port values, to a directory."""
        floats = C.c_float * 1
        keep = {}
        atom_float = self.u.map(ATOM + "Float")

        def get_value(symbol, _user, size, vtype):
            sym = symbol.decode()
            if sym not in symbols:
                size[0] = 0
                return None
            keep[sym] = floats(float(p.controls[symbols.index(sym)]))
            size[0], vtype[0] = 4, atom_float
            return C.addressof(keep[sym])

        cb = self.GET_VALUE(get_value)
        d = str(directory).encode()
        state = self.L.lilv_state_new_from_instance(
            p.lilv_plugin, p.lilv_instance, C.addressof(self.u.map_struct), None, d, d, d, cb,
            None, 1 | 2, C.addressof(self.features))
        assert state
        rc = self.L.lilv_state_save(self.world, C.addressof(self.u.map_struct),
                                    C.addressof(self.u.unmap_struct), state, None, d,
                                    b"state.ttl")
        self.L.lilv_state_free(state)
        assert rc == 0

    def restore(self, p: Plugin, symbols: list[str], directory: Path) -> str:
        state = self.L.lilv_state_new_from_file(self.world, C.addressof(self.u.map_struct), None,
                                                str(directory / "state.ttl").encode())
        assert state
        uri = self.L.lilv_node_as_uri(self.L.lilv_state_get_plugin_uri(state)).decode()

        def set_value(symbol, _user, value, size, vtype):
            sym = symbol.decode()
            assert size == 4 and vtype == self.u.map(ATOM + "Float"), (sym, size)
            p.controls[symbols.index(sym)] = C.cast(value, C.POINTER(C.c_float)).contents.value

        cb = self.SET_VALUE(set_value)
        self.L.lilv_state_restore(state, p.lilv_instance, cb, None, 0, C.addressof(self.features))
        self.L.lilv_state_free(state)
        return uri

    def close(self, p: Plugin):
        if p.active:
            p.deactivate()
        self.L.lilv_instance_free(p.lilv_instance)     # calls cleanup
        p.h = None


def _lilv_saved_state(build, directory: Path, moved: dict) -> None:
    """A state saved through lilv after moving parameters: the first of `moved` by
    patch:Set (its port stays at the preset's value), the others by port."""
    tables = build["tables"]
    symbols = [p["key"] for p in tables["params"]]
    lilv = Lilv(build["bundle"], Urids())
    a = lilv.instantiate(_uri(tables["presets"][0]["name"]), len(symbols))
    a.controls[:] = np.array(tables["presets"][0]["values"], dtype=np.float32)
    a.activate()
    first = next(iter(moved))
    for key, value in moved.items():
        if key == first:
            a.run(BLOCK, [(17, "set", (key, value, "Float"))])
        else:
            a.controls[symbols.index(key)] = value
    a.run(BLOCK)
    lilv.save(a, symbols, directory)
    lilv.close(a)


def test_state_through_lilv_renders_the_same_samples(build, tmp_path):
    """lilv_state_new_from_instance + lilv_state_save (state.ttl in a directory), then
    lilv_state_new_from_file + lilv_state_restore into a fresh instance (ports and the
    plugin's state): the same MIDI renders what the saved parameters render."""
    tables = build["tables"]
    symbols = [p["key"] for p in tables["params"]]
    moved = _moved(build)
    first = next(iter(moved))
    _lilv_saved_state(build, tmp_path, moved)
    text = (tmp_path / "state.ttl").read_text()
    assert lv2_ttl.PARAM_PREFIX + first in text and lv2_ttl.STATE_TOML in text
    lilv = Lilv(build["bundle"], Urids())
    b = lilv.instantiate(_uri(tables["presets"][0]["name"]), len(symbols))
    b.controls[:] = np.array(tables["presets"][0]["values"], dtype=np.float32)
    uri = lilv.restore(b, symbols, tmp_path)
    assert uri == _uri(tables["presets"][0]["name"])
    b.activate()
    out_b = _play(build, b, None, NOTES, blocks=20)[0]
    lilv.close(b)
    # the same values set directly (the saved port values on the ports, the gain by state)
    lib = Lib(build["so"])
    c = _fresh(build, lib)
    c.restore({lv2_ttl.PARAM_PREFIX + k: (struct.pack("<d", v), ATOM + "Double", 3)
               for k, v in moved.items()})
    for k, v in moved.items():
        if k != first:
            c.controls[symbols.index(k)] = v
    c.activate()
    out_c = _play(build, c, None, NOTES, blocks=20)[0]
    c.close()
    assert np.abs(out_b).max() > 0.01
    np.testing.assert_array_equal(out_b, out_c)


# --- live: jalv under JACK -------------------------------------------------------------------------
def _unavailable(reason):
    if REQUIRE_JACK:
        pytest.fail(f"UNDERTONE_REQUIRE_JACK=1 but {reason}")
    pytest.skip(reason)


@pytest.fixture(scope="module")
def jack_server():
    for tool in ("jalv", "jack_midiseq", "jack_rec", "jack_connect", "jack_lsp",
                 "jack_simple_client"):
        if shutil.which(tool) is None:
            _unavailable(f"{tool} is not installed (Debian: jalv, jackd2)")
    try:
        server = JackServer.acquire()
    except RuntimeError as exc:
        _unavailable(f"no JACK server: {exc}")
    try:
        yield server
    finally:
        server.release()


def _jack_ports(env):
    r = subprocess.run(["jack_lsp"], env=env, capture_output=True, text=True, timeout=10)
    return set(r.stdout.split())


def _wait_ports(env, names, proc, timeout=15.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if set(names) <= _jack_ports(env):
            return
        if proc.poll() is not None:
            raise AssertionError(f"{proc.args[0]} exited with {proc.returncode}")
        time.sleep(0.1)
    raise AssertionError(f"ports {names} did not appear")


class Jalv:
    def __init__(self, build, tmp: Path, args, name=JALV_CLIENT):
        self.env = _lv2_env(build)
        self.name = name
        self.log = open(tmp / f"{name}.log", "w")
        self.proc = subprocess.Popen(["jalv", "-n", name, "-x", *args], stdin=subprocess.PIPE,
                                     stdout=self.log, stderr=subprocess.STDOUT, env=self.env,
                                     start_new_session=True)
        _wait_ports(self.env, [f"{name}:events_in", f"{name}:out_l", f"{name}:out_r"],
                    self.proc)

    def stop(self):
        try:
            self.proc.stdin.close()          # console jalv exits at the end of its input
            self.proc.wait(timeout=5)
        except (subprocess.TimeoutExpired, OSError):
            stop_process(self.proc)
        self.log.close()


class XrunWatch:
    """Graph-wide xrun notifications (fallback when the server log is not readable)."""

    def __init__(self):
        import jack
        self.count = 0
        self.client = jack.Client("ut_lv2_xruns", no_start_server=True)
        self.client.set_xrun_callback(self._xrun)
        self.client.activate()

    def _xrun(self, _delay):
        self.count += 1

    def close(self):
        self.client.deactivate()
        self.client.close()


def _live(build, tmp, seconds, jalv_args, *, reference=False, server=None):
    """jalv + jack_midiseq -> jalv:events_in; jack_rec <- jalv:out_l/out_r for `seconds`;
    jack_simple_client beside it if `reference`. Returns (audio (n, 2), fs, xruns)."""
    env = _lv2_env(build)
    jalv = Jalv(build, tmp, jalv_args)
    seq = ref = watch = None
    try:
        args = [str(LOOP)] + [str(x) for n in LIVE_NOTES for x in n]
        seq = subprocess.Popen(["jack_midiseq", "ut_lv2_seq", *args], env=env,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               start_new_session=True)
        _wait_ports(env, ["ut_lv2_seq:out"], seq)
        subprocess.run(["jack_connect", "ut_lv2_seq:out", f"{JALV_CLIENT}:events_in"], env=env,
                       check=True, timeout=10)
        if reference:
            ref = CReference()
            ref.start()
            if server is not None and server.log_path is None:
                try:
                    watch = XrunWatch()
                except Exception:           # no JACK-Client: graph-wide counts unavailable
                    watch = None
        time.sleep(0.3)
        mark = server.log_mark() if server is not None else 0
        wav = tmp / "rec.wav"
        t0 = time.monotonic()
        r = subprocess.run(["jack_rec", "-f", str(wav), "-d", str(seconds), "-b", "24",
                            f"{JALV_CLIENT}:out_l", f"{JALV_CLIENT}:out_r"], env=env,
                           capture_output=True, text=True, timeout=seconds + 30)
        wall = time.monotonic() - t0
        assert r.returncode == 0, r.stderr
        xruns = None
        if server is not None and reference:
            log = server.xruns_since(mark)
            if log is not None:
                xruns = {"ours": log.get(JALV_CLIENT, 0), "c_client": log.get(ref.name, 0),
                         "driver": log.get("<driver>", 0), "source": "server log"}
            elif watch is not None:
                xruns = {"ours": watch.count, "c_client": 0, "driver": None,
                         "source": "graph-wide notifications"}
        assert jalv.proc.poll() is None, "jalv died"
    finally:
        if watch is not None:
            watch.close()
        if ref is not None:
            ref.stop()
        if seq is not None:
            stop_process(seq)
        jalv.stop()
    import soundfile as sf
    audio, fs = sf.read(str(wav), dtype="float32", always_2d=True)
    return audio, fs, xruns, wall


def _notes(x, fs, min_len):
    """(start, stop) of the sounding stretches of x (128-frame RMS above -50 dBFS)."""
    n = len(x) // PERIOD
    rms = np.sqrt(np.mean(x[: n * PERIOD].astype(np.float64).reshape(n, PERIOD) ** 2, axis=1))
    on = np.concatenate([[0], (rms > 10 ** (-50 / 20)).astype(np.int8), [0]])
    edges = np.flatnonzero(np.diff(on))
    return [(a * PERIOD, b * PERIOD) for a, b in zip(edges[::2], edges[1::2])
            if (b - a) * PERIOD >= min_len]


def _pitch_report(audio, fs):
    """Every note of the recording: (key, cents, level) -- key from the loop's notes."""
    out = []
    x = audio[:, 0]
    hold = min(n[2] for n in LIVE_NOTES)
    for a, b in _notes(x, fs, int(0.5 * hold)):
        seg = x[a + 2048: b - 4096]          # past the onset, before the release
        if a == 0 or b >= len(x) - PERIOD or len(seg) < 0.2 * fs:
            continue                         # cut by the recording's start or end
        cands = []
        for _, key, _ in LIVE_NOTES:
            f0 = 440.0 * 2 ** ((key - 69) / 12)
            hz = A.pitch_hz(seg, fs, min_period_s=0.8 / f0, max_period_s=1.25 / f0)
            if np.isfinite(hz):
                cands.append((abs(1200 * np.log2(hz / f0)), key, 1200 * np.log2(hz / f0)))
        _, key, cents = min(cands)
        out.append((key, cents, float(np.sqrt(np.mean(seg.astype(np.float64) ** 2)))))
    return out


@pytest.mark.live
def test_jalv_live_pitch_and_xruns(build, jack_server, tmp_path):
    """jalv runs the plugin under JACK; jack_midiseq plays, jack_rec records, 20 s beside
    jack_simple_client: every note at pitch, xruns within the JACK test's margin."""
    audio, fs, xruns, wall = _live(build, tmp_path, LIVE_WINDOW_S,
                                   [_uri(build["tables"]["presets"][0]["name"])],
                                   reference=True, server=jack_server)
    assert fs == SAMPLE_RATE
    assert abs(len(audio) - LIVE_WINDOW_S * fs) <= 2 * PERIOD + 0.01 * LIVE_WINDOW_S * fs
    # an xrun anywhere in the graph drops or repeats a period of the recording (or lets
    # jack_rec copy the two outputs while jalv writes them) and can spoil the note it falls
    # in: what it spoils is counted against the xruns the server log blames
    spoiled = 1 if xruns is None else \
        xruns["ours"] + xruns["c_client"] + (xruns.get("driver") or 0)
    n = audio.shape[0] // PERIOD * PERIOD                               # STUB-SPECIFIC: mono
    torn = np.flatnonzero((audio[:n, 0] != audio[:n, 1]).reshape(-1, PERIOD).any(axis=1))
    assert torn.size <= spoiled, (torn, xruns)
    notes = _pitch_report(audio, fs)
    cents = np.array([c for _, c, _ in notes])
    keys = sorted({k for k, _, _ in notes})
    print(f"\n[lv2] jalv live, {LIVE_WINDOW_S:.0f} s ({wall:.1f} s wall): {len(notes)} notes "
          f"measured, keys {keys}, pitch error cents max |{np.abs(cents).max():.2e}| "
          f"(mean {cents.mean():+.2e}); xruns {xruns}")
    # two notes a loop, a loop a second: all but the cut ones measured
    assert len(notes) >= 2 * LIVE_WINDOW_S / (LOOP / fs) - 3
    assert keys == sorted(k for _, k, _ in LIVE_NOTES)
    # STUB-SPECIFIC: a steady sine, so the whole sustained note is at pitch (the real core
    # is measured on its settled part, against the offline engine), and jack_midiseq's
    # velocity 64 -> level * 64/127 peak, RMS / sqrt(2). The median note is exact; a note
    # off in pitch or level is one an xrun spoiled: one per xrun, a tenth at most.
    levels = np.array([lv for _, _, lv in notes])
    target = _stub_rms(build, 0)
    assert np.median(levels) == pytest.approx(target, rel=0.02), levels
    off = np.flatnonzero(~np.isclose(levels, target, rtol=0.02) |
                         (np.abs(cents) > PITCH_CENTS))
    assert off.size <= min(spoiled, len(notes) // 10), (off, levels[off], cents[off], xruns)
    if xruns is None:
        pytest.skip("per-client xruns unavailable (server log not readable, no JACK-Client)")
    allowed = max(xruns["c_client"], XRUN_FLOOR) + xrun_margin(xruns["c_client"])
    assert xruns["ours"] <= allowed, (allowed, xruns)


def _stub_rms(build, preset, level=None):
    """STUB-SPECIFIC: the RMS of a sustained jack_midiseq note (velocity 64)."""
    pre = build["tables"]["presets"][preset]
    if level is None:
        level = pre["values"][_param_index(build, "level")]
    return level * 64 / 127 / np.sqrt(2)


def _sustained(audio, fs):
    x = audio[:, 0]
    out = []
    for a, b in _notes(x, fs, int(0.2 * fs)):
        seg = x[a + 2048: b - 4096]
        if a > 0 and b < len(x) - PERIOD and len(seg) >= 0.2 * fs:
            out.append(seg)
    return out


def _cents_off(seg, fs, f0, windows=4):
    """|pitch error| of a sustained note in cents: the median over ``windows`` equal
    parts, so a period that an xrun dropped or repeated in one part (a phase jump the
    recording keeps) does not move the figure; a wrong pitch moves every part."""
    parts = np.array_split(seg, windows)
    cents = [1200 * np.log2(A.pitch_hz(p, fs, min_period_s=0.8 / f0, max_period_s=1.25 / f0)
                            / f0) for p in parts]
    return abs(float(np.median(cents)))


@pytest.mark.live
def test_jalv_live_loads_a_lilv_state_and_control_values_STUB(build, jack_server, tmp_path):
    """``jalv -l DIR`` with a state saved by lilv (level by patch:Set, so only the plugin's
    state has it; tuning +100 cents by port): the live recording plays with both; and
    ``jalv -c level=X`` (a control port set by the host) plays at that level.
    STUB-SPECIFIC: the stub's "level" and "tuning_cents" parameters."""
    pre = build["tables"]["presets"][0]
    level0 = pre["values"][_param_index(build, "level")]
    moved = {"level": level0 / 4, "tuning_cents": 100.0}
    state_dir = tmp_path / "state"
    state_dir.mkdir()
    _lilv_saved_state(build, state_dir, moved)
    results = {}
    for label, args in (("state", ["-l", str(state_dir)]),
                        ("port", ["-c", f"level={level0 / 2}", _uri(pre["name"])])):
        run_dir = tmp_path / f"run_{label}"
        run_dir.mkdir()
        audio, fs, _, _ = _live(build, run_dir, 4.0, args)
        results[label] = _sustained(audio, fs)
        assert len(results[label]) >= 4, label
    print(f"\n[lv2] jalv -l (lilv state): {len(results['state'])} notes; jalv -c: "
          f"{len(results['port'])} notes")
    f0s = [440.0 * 2 ** ((k + 1 - 69) / 12) for _, k, _ in LIVE_NOTES]   # a semitone up
    for seg in results["state"]:
        rms = float(np.sqrt(np.mean(seg.astype(np.float64) ** 2)))
        assert rms == pytest.approx(_stub_rms(build, 0, level0 / 4), rel=0.03)
        cents = min(_cents_off(seg, fs, f) for f in f0s)
        assert cents <= PITCH_CENTS
    for seg in results["port"]:
        rms = float(np.sqrt(np.mean(seg.astype(np.float64) ** 2)))
        assert rms == pytest.approx(_stub_rms(build, 0, level0 / 2), rel=0.03)
