"""The block's rare parts are called by address (kernels.part_table), not linked in.

What must hold: the callers hold no copy of the parts (that is what saves the cold
start its second optimisation of everything), the table never holds an address of a
part compiled for other types or another result than its callers were compiled
for, and a float64 and a float32 engine in one process each get their own parts.
The samples are unchanged (the sample digests of test_prebuild, test_aot's library
against numba, and every physics test run through these calls).
"""

import numpy as np
import pytest
from numba import njit, types

from undertone.engine.kernels import engine_block as EB
from undertone.engine.kernels import part_table as PT
from undertone.engine.kernels import string_lanes as SL
from undertone.engine.model import presets
from undertone.engine.runtime import backend
from undertone.engine.runtime.engine import Engine


def _engine(precision="float64"):
    eng = Engine(presets.load_instrument("violin"), precision)
    eng.activate(48000, 64, 1, backend="numba")
    return eng


def _part_types(eng, dispatcher):
    return backend.part_types(dispatcher, backend.entry_types(eng))


def _defined_functions(llvm_ir: str) -> list:
    return [line for line in llvm_ir.splitlines() if line.startswith("define ")]


def test_callers_hold_no_copy_of_their_parts():
    eng = _engine()
    cases = ((EB.engine_process, backend.entry_types(eng),
              ("process_chunk", "apply_event", "silence_voice")),
             (SL.process_chunk, _part_types(eng, SL.process_chunk),
              ("transition_lanes", "exponential_lanes", "output_lanes", "retune")))
    for caller, argtypes, parts in cases:
        # cache=False: a cached dispatcher keeps no IR to inspect
        options = {k: v for k, v in caller.targetoptions.items() if k != "nopython"}
        fresh = njit(**dict(options, cache=False))(caller.py_func)
        fresh.compile(argtypes)
        defined = _defined_functions(fresh.inspect_llvm(argtypes))
        assert defined, caller
        for name in parts:
            assert not [d for d in defined if name in d], (caller, name)
        assert f"@{PT.SYMBOL}" in fresh.inspect_llvm(argtypes)


def test_every_part_of_a_running_engine_has_its_address():
    eng = _engine()
    for name in PT.PARTS:
        assert PT.TABLE[PT.slot(name, "float64")] != 0, name
    eng.process(np.zeros((64, 1), np.float32), None)


def test_float64_and_float32_engines_get_their_own_parts():
    _engine("float64")
    _engine("float32")
    for name, (dispatcher, _returns, _at) in PT.PARTS.items():
        a, b = PT.TABLE[PT.slot(name, "float64")], PT.TABLE[PT.slot(name, "float32")]
        assert a != 0 and b != 0 and a != b, name
        lanes = {str(sig[PT.PARTS[name][2]].dtype) for sig in dispatcher.signatures}
        assert {"float64", "float32"} <= lanes, name


def test_a_part_compiled_for_other_types_than_its_callers_is_refused(monkeypatch):
    eng = _engine()
    argtypes = _part_types(eng, SL.output_lanes)
    k = PT.slot("output_lanes", "float64")
    # what a caller compiled with a non-contiguous lanes array would have recorded
    other = tuple(types.float64[:, :] if t == argtypes[2] else t for t in argtypes)
    monkeypatch.setitem(PT.CALLED, k, other)
    with pytest.raises(RuntimeError, match="output_lanes: its slot and callers are bound to"):
        PT.compiled("output_lanes", argtypes)


def test_a_part_whose_result_differs_from_its_declaration_is_refused(monkeypatch):
    eng = _engine()
    dispatcher, _returns, lanes_at = PT.PARTS["exponential_lanes"]
    monkeypatch.setitem(PT.PARTS, "exponential_lanes", (dispatcher, types.none, lanes_at))
    with pytest.raises(RuntimeError, match="exponential_lanes returns int64, its callers "
                                           "expect none"):
        PT.compiled("exponential_lanes", _part_types(eng, dispatcher))


def test_a_second_signature_for_one_slot_is_a_typing_error(monkeypatch):
    from numba.core.errors import TypingError

    eng = _engine()
    argtypes = _part_types(eng, SL.output_lanes)
    k = PT.slot("output_lanes", "float64")
    monkeypatch.setitem(PT.CALLED, k, argtypes)

    def caller(c, o, lanes, lane_i, lane_f, body_lanes, ist, fst, bridge_scale, body_scale,
               mix_body, mix_bridge):
        SL.output_lanes_by_address(c, o, lanes, lane_i, lane_f, body_lanes, ist, fst,
                                   bridge_scale, body_scale, mix_body, mix_bridge)

    other = list(argtypes)
    other[8] = types.float32                  # bridge_scale of another type
    with pytest.raises(TypingError, match="called by address with two signatures"):
        njit(cache=False)(caller).compile(tuple(other))
    # the same against the part the slot holds, with no caller typed in this process
    # (a cached caller's process)
    monkeypatch.delitem(PT.CALLED, k)
    monkeypatch.setitem(PT.FILLED, k, argtypes)
    with pytest.raises(TypingError, match="called by address with two signatures"):
        njit(cache=False)(caller).compile(tuple(other))
    assert k not in PT.CALLED                 # the refused caller recorded nothing


def test_an_empty_slot_skips_its_part_instead_of_calling_address_0():
    """A table nobody filled is a bug; on the audio thread it must cost the sound,
    not the process."""
    from undertone.engine.runtime.events import EventBuffer

    eng = _engine()
    k = PT.slot("process_chunk", "float64")
    address = PT.TABLE[k]
    ev = EventBuffer(4)
    ev.note_on(0, 55, 0.8)
    out = np.zeros((64, 1), np.float32)
    try:
        PT.TABLE[k] = 0
        eng.process(out, ev)
        for _ in range(10):
            eng.process(out, None)
        assert not np.any(out)                  # no string advanced: silence
    finally:
        PT.TABLE[k] = address
    for _ in range(40):
        eng.process(out, None)
    assert np.any(out)                          # the same engine plays with its slot filled
