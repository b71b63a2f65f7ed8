"""Cold start: helper processes compile engine_process's parts into numba's cache.

What must hold: the helpers compile each part for exactly the types
engine_process calls it with (or their work is wasted), the engine then loads
them instead of compiling them, it renders the same samples however its kernels
were built, a warm start starts no helper, and a failed helper costs only time.
"""

import ast
import json
import os
import pathlib
import subprocess
import sys

import pytest

from undertone.engine.kernels import engine_block as EB

ROOT = pathlib.Path(__file__).resolve().parents[1]
PARTS = [p for plan in EB.PREBUILD for p in plan]

# Renders a chord on the violin (strings mode) and on a poly pad; prints what the
# helpers did, the samples' digest, which parts the engine loaded or compiled, and
# each part's compiled signatures beside the types prebuild predicts for it.
PROBE = r"""
import hashlib, json, os, sys
import numpy as np
from undertone.engine.model import presets
from undertone.engine.runtime.engine import Engine
from undertone.engine.runtime.events import EventBuffer
from undertone.engine.kernels import engine_block as EB
import undertone.engine.runtime.prebuild as PB
if sys.argv[1] == "break-a-helper":
    run = PB._run
    def run_or_fail(plan, done_fd, reads):
        if plan[0][0][0] is EB.PREBUILD[0][0]:
            os._exit(1)                          # the first helper dies at once
        run(plan, done_fd, reads)
    PB._run = run_or_fail
    # Were the other helper to miss that, it would wait out this and the test's timeout.
    PB.WAIT_S = 3600.0
out = {}
for name in ("violin", "poly-pad"):
    e = Engine(presets.load_instrument(name))
    e.activate(48000, 256, 1)
    out.setdefault("status", e.prebuild_status)
    ev = EventBuffer()
    y = np.zeros((48000 // 4, 1), np.float32)
    for i, pos in enumerate(range(0, y.shape[0], 256)):
        ev.clear()
        if i == 1:
            for k, key in enumerate((43, 50, 57, 64)):
                ev.note_on(17 * k, key, 0.8)
        e.process(y[pos:pos + 256], ev)
    out[name] = hashlib.sha1(y.tobytes()).hexdigest()
    out[name + "_rms"] = float(np.sqrt(np.mean(y.astype(np.float64) ** 2)))
types = PB.arg_types((0, np.zeros((0, 1), np.float32), e.no_events, 0) + e._process_args)
parts = [p for plan in EB.PREBUILD for p in plan]
out["loaded"] = {p.__name__: sum(p.stats.cache_hits.values()) for p in parts}
out["compiled"] = {p.__name__: sum(p.stats.cache_misses.values()) for p in parts}
out["signatures"] = {p.__name__: [str(s) for s in p.signatures] for p in parts}
out["predicted"] = {p.__name__: str(PB.part_types(EB.engine_process, types, p, EB.PART_OWN_TYPES))
                    for p in parts}
out["process_cached"] = PB.is_cached(EB.engine_process, types)
print(json.dumps(out))
"""


def _probe(cache_dir, mode="plain", **extra):
    env = dict(os.environ)
    env.pop("UNDERTONE_PREBUILD", None)
    # numba's cold start is what is measured: never an engine library (runtime.aot)
    env.update(NUMBA_CACHE_DIR=str(cache_dir), UNDERTONE_AOT="0", **extra)
    run = subprocess.run([sys.executable, "-c", PROBE, mode], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    return json.loads(run.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    """A cold start without helpers: every part compiled in the engine's process
    (``dir``: the numba cache it filled)."""
    cache = tmp_path_factory.mktemp("serial")
    return dict(_probe(cache, UNDERTONE_PREBUILD="0"), dir=str(cache))


def test_each_part_is_compiled_for_the_types_prebuild_predicts(serial):
    assert serial["status"] == []
    for name, sigs in serial["signatures"].items():
        # One signature, the predicted one: a call site passing other types (a
        # literal constant, say) would compile the part again and waste the helper's work.
        assert sigs == [serial["predicted"][name]], name


def _kernel_functions() -> dict:
    """Every function defined in engine/kernels, by name (njit, helper or Python)."""
    import importlib
    import types
    found = {}
    for path in (ROOT / "engine" / "kernels").glob("*.py"):
        module = importlib.import_module(f"undertone.engine.kernels.{path.stem}")
        for name, obj in vars(module).items():
            fn = getattr(obj, "py_func", obj)
            if isinstance(fn, types.FunctionType) and fn.__module__ == module.__name__:
                found.setdefault(name, []).append(obj)
    return found


def _reachable(fn, functions, seen=None) -> set:
    """The kernel functions ``fn`` can call, directly or through others (by name)."""
    seen = set() if seen is None else seen
    for name in getattr(fn, "py_func", fn).__code__.co_names:
        for callee in functions.get(name, ()):
            if callee not in seen:
                seen.add(callee)
                _reachable(callee, functions, seen)
    return seen


def test_each_part_waits_for_exactly_the_parts_it_calls_from_the_other_helper():
    """A missing wait compiles the other helper's part a second time (or loads it
    half-written); a needless one idles a core."""
    functions = _kernel_functions()
    for plan in EB.PREBUILD:
        for part in plan:
            others = {q for other in EB.PREBUILD if other is not plan for q in other}
            calls = _reachable(part, functions) & others
            assert calls == set(EB.PREBUILD_NEEDS.get(part, ())), part.__name__


def test_a_cold_start_loads_the_parts_the_helpers_compiled(tmp_path, serial):
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("one core: the engine runs no compile helpers (by design)")
    cold = _probe(tmp_path)
    assert cold["status"] == [0, 0]
    # engine_process's parts came from the cache (the engine compiled engine_process
    # itself meanwhile); the engine compiled no part.
    assert cold["loaded"]["process_chunk"] >= 1 and cold["loaded"]["apply_event"] >= 1
    assert not any(cold["compiled"].values()), cold["compiled"]
    assert cold["violin_rms"] > 1e-3 and cold["poly-pad_rms"] > 1e-3
    # The same samples, bit for bit, as the engine that compiled everything itself.
    assert (cold["violin"], cold["poly-pad"]) == (serial["violin"], serial["poly-pad"])

    warm = _probe(tmp_path)
    assert warm["status"] == [] and warm["process_cached"] is True
    assert (warm["violin"], warm["poly-pad"]) == (serial["violin"], serial["poly-pad"])


def test_a_start_whose_parts_are_missing_runs_the_helpers(tmp_path, serial):
    """engine_process is saved seconds before the last part: a start interrupted in
    between leaves it cached and parts missing. The next start compiles those in
    the helpers again, not one by one in the engine's process."""
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("one core: the engine runs no compile helpers (by design)")
    import shutil
    cache = tmp_path / "cache"
    shutil.copytree(serial["dir"], cache)
    gone = [f for f in cache.rglob("*.nbi") if f.name.split("-")[0].split(".")[-1]
            in {p.__name__ for p in EB.PREBUILD[1]}]
    assert gone
    for index in gone:
        index.unlink()
    again = _probe(cache)
    assert again["status"] == [0, 0]
    assert not any(again["compiled"].values()), again["compiled"]
    assert (again["violin"], again["poly-pad"]) == (serial["violin"], serial["poly-pad"])


def test_a_failed_helper_costs_only_time(tmp_path, serial):
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("one core: the engine runs no compile helpers (by design)")
    broken = _probe(tmp_path, "break-a-helper")
    assert broken["status"] == [1, 0]
    # What the failed helper would have compiled, the engine compiled itself.
    assert all(broken["compiled"][p.__name__] == 1 for p in EB.PREBUILD[0]), broken["compiled"]
    assert (broken["violin"], broken["poly-pad"]) == (serial["violin"], serial["poly-pad"])


def _kernel_parts() -> set:
    """Names of every kernel compiled without a Python entry point (_flags.PART)."""
    return {name for name, objs in _kernel_functions().items()
            if any(getattr(o, "targetoptions", {}).get("no_cpython_wrapper") for o in objs)}


def _compiled(node) -> bool:
    """A function numba compiles (decorated njit, helper or a helper factory)."""
    for d in node.decorator_list:
        target = d.func if isinstance(d, ast.Call) else d
        name = target.attr if isinstance(target, ast.Attribute) else getattr(target, "id", "")
        if name in ("njit", "jit", "helper", "register_jitable", "_piece", "intrinsic"):
            return True
    return False


def _python_calls(tree):
    """Calls made by Python code: the bodies of compiled functions are skipped."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and _compiled(node):
            continue
        if isinstance(node, ast.Call):
            yield node
        stack.extend(ast.iter_child_nodes(node))


def test_no_python_code_calls_a_part():
    """A part has no Python entry point: calling one from Python would jump to a
    missing wrapper. Only compiled code may call them."""
    parts = _kernel_parts()
    assert {p.__name__ for p in PARTS if p.targetoptions.get("no_cpython_wrapper")} <= parts
    for path in [p for top in ("engine", "cli", "tests", "benchmarks", "presets", "scripts")
                 for p in (ROOT / top).rglob("*.py")]:
        for node in _python_calls(ast.parse(path.read_text())):
            f = node.func
            called = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None)
            assert called not in parts, f"{path}:{node.lineno} calls part {called}"
