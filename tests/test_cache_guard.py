"""numba caches a kernel by its own file only; the guard drops a cache whose sources changed."""

import os

from undertone.engine.kernels import _cache_guard as G


def _cached(path, *names):
    os.makedirs(path, exist_ok=True)
    for n in names:
        with open(os.path.join(path, n), "w") as f:
            f.write("x")


def test_cache_is_dropped_exactly_when_a_source_changes(tmp_path):
    src = tmp_path / "kernels"
    src.mkdir()
    (src / "block.py").write_text("A = 1\n")
    other = tmp_path / "midi.py"
    other.write_text("B = 1\n")
    cache = G.cache_dir(str(src))
    mine = ("block.run-10.py311.nbi", "block.run-10.py311.1.nbc")
    _cached(cache, *mine, "elsewhere.f-3.py311.nbi")

    G.drop_stale(str(src), [str(other)])          # no stamp yet: provenance unknown
    left = set(os.listdir(cache))
    assert not left & set(mine) and "elsewhere.f-3.py311.nbi" in left

    _cached(cache, *mine)
    G.drop_stale(str(src), [str(other)])          # nothing changed: the cache stays
    assert set(mine) <= set(os.listdir(cache))

    other.write_text("B = 2\n")                    # a dependency changed
    G.drop_stale(str(src), [str(other)])
    assert not set(mine) & set(os.listdir(cache))

    _cached(cache, *mine)
    (src / "block.py").write_text("A = 2\n")       # its own source changed
    G.drop_stale(str(src), [str(other)])
    assert not set(mine) & set(os.listdir(cache))

    _cached(cache, *mine)
    G.drop_stale(str(src), [str(other)], salt="strict_math=True")   # other compile flags
    assert not set(mine) & set(os.listdir(cache))


def test_the_engine_kernels_cache_carries_the_current_stamp():
    import undertone.engine.kernels  # noqa: F401  (importing runs the guard)
    path = G.cache_dir(G.KERNELS_DIR)
    with open(os.path.join(path, G.STAMP)) as f:
        stamp = f.read().strip()
    files = sorted(p for p in (os.path.join(G.KERNELS_DIR, n) for n in os.listdir(G.KERNELS_DIR))
                   if p.endswith(".py"))
    from undertone.engine.kernels._flags import SALT
    from undertone.engine.kernels._flags import STRICT_MATH
    assert SALT == f"strict_math={STRICT_MATH} package=undertone.engine.kernels"
    assert stamp == G.sources_digest(files, SALT)
