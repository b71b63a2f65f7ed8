"""Drop numba's cached kernels when any kernel source changed.

numba keys each cached function by its own source file only. A kernel that
calls into another file (an njit callee, or a ``_flags.helper`` part compiled
into it) keeps the old code of that file after it changes, and runs it: after
editing string_lanes.py, engine_block's cached engine_process silently played
the previous version. So a digest of all the sources a cache depends on is kept
beside it, and the cached files are removed when the digest differs. A fresh
checkout (CI, a user's install) compiles anyway; this only matters while
developing, where the stale code is a wrong result, not a slow one.
"""

import glob
import hashlib
import os

from numba.core.caching import CacheImpl

KERNELS_DIR = os.path.dirname(os.path.abspath(__file__))
STAMP = "undertone-sources.sha1"


def _probe():
    pass


def cache_dir(source_dir: str) -> str | None:
    """Where numba caches functions defined in ``source_dir`` (its own locator rules)."""
    sources = sorted(glob.glob(os.path.join(source_dir, "*.py")))
    if not sources:
        return None
    py_file = sources[0]              # the locators only look at the directory
    for locator in CacheImpl._locator_classes:
        found = locator.from_function(_probe, py_file)
        if found is not None:
            return found.get_cache_path()
    return None


def sources_digest(files, salt: str = "") -> str:
    h = hashlib.sha1(salt.encode())
    for path in files:
        h.update(os.path.basename(path).encode())
        with open(path, "rb") as f:
            h.update(f.read())
    return h.hexdigest()


def drop_stale(source_dir: str, depends_on=(), salt: str = "") -> None:
    """Remove the cached functions of ``source_dir`` if its sources, the files
    ``depends_on`` (directories: their .py files) or ``salt`` changed. The salt
    carries compile settings numba's cache does not key on (strict math)."""
    path = cache_dir(source_dir)
    if path is None:
        return
    files = []
    for item in (source_dir, *depends_on):
        files += sorted(glob.glob(os.path.join(item, "*.py"))) if os.path.isdir(item) else [item]
    digest = sources_digest(files, salt)
    stamp = os.path.join(path, STAMP)
    try:
        with open(stamp) as f:
            if f.read().strip() == digest:
                return
    except OSError:
        pass
    modules = {os.path.splitext(os.path.basename(p))[0]
               for p in glob.glob(os.path.join(source_dir, "*.py"))}
    try:
        os.makedirs(path, exist_ok=True)       # a first run's cache starts with its stamp
        for name in os.listdir(path):
            if name.endswith((".nbi", ".nbc")) and name.split(".", 1)[0] in modules:
                os.remove(os.path.join(path, name))
        tmp = f"{stamp}.{os.getpid()}"
        with open(tmp, "w") as f:
            f.write(digest + "\n")
        os.replace(tmp, stamp)
    except OSError:
        pass        # a read-only or shared cache: numba still works, only staleness remains
