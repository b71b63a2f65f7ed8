"""The regime-map cell cache: one small JSON file per simulated cell.

A cell of a regime map is a pure function of its inputs (preset content, finger
stop, bow force, speed and position, duration, sample rate, settling time and
the engine's fingerprint), so its result can be kept and reused: an
interrupted map resumes where it stopped, and a refined map (more points on
the same axes) computes only the new cells.

Layout::

    DIR/<key[:2]>/<key>.json      key = sha256 of the canonical JSON of the inputs

Each file holds ``{"format", "key", "inputs", "result", "elapsed_s"}``. A file
is used only if its format, key and inputs all match what was asked for; a
damaged or foreign file counts as a miss and is overwritten. Every file is
written to a temporary name beside it and renamed when complete, so a killed
run never leaves a half-written cell behind (at worst a stray ``.*.part.json``
temporary, which is never read).

The default folder is ``$UNDERTONE_CACHE_DIR/maps``, else
``$XDG_CACHE_HOME/undertone/maps``, else ``~/.cache/undertone/maps``.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from ..errors import AudioFileError
from .audiofile import atomic_path

FORMAT = 1


def default_cache_dir() -> Path:
    """Where map cells are kept when no folder is given."""
    root = os.environ.get("UNDERTONE_CACHE_DIR")
    if root:
        return Path(root) / "maps"
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".cache"
    return base / "undertone" / "maps"


def canonical_json(value) -> str:
    """Deterministic JSON text (sorted keys, no spaces; floats as ``repr``, exact)."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


def cell_key(inputs: dict) -> str:
    """The cache key of a cell: sha256 (hex) of its canonical inputs."""
    return hashlib.sha256(canonical_json(inputs).encode("utf-8")).hexdigest()


def normalise(value):
    """``value`` as it comes back from a JSON round trip (tuples become lists, ...)."""
    return json.loads(canonical_json(value))


class CellCache:
    """Map cells stored as JSON files under ``folder``.

    Parameters
    ----------
    folder : path
        Created (with parents) on first use.
    """

    def __init__(self, folder):
        self.folder = Path(folder)
        self._ready = False

    def __repr__(self) -> str:
        return f"CellCache({str(self.folder)!r})"

    def path(self, key: str) -> Path:
        return self.folder / key[:2] / f"{key}.json"

    def load(self, key: str, inputs: dict) -> dict | None:
        """The stored result of the cell ``key`` with these ``inputs``, or None."""
        path = self.path(key)
        try:
            record = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError):
            return None
        if not isinstance(record, dict) or record.get("format") != FORMAT:
            return None
        if record.get("key") != key or record.get("inputs") != normalise(inputs):
            return None
        result = record.get("result")
        return result if isinstance(result, dict) else None

    def store(self, key: str, inputs: dict, result: dict, elapsed_s: float = 0.0) -> Path:
        """Write one cell atomically; returns its path."""
        path = self.path(key)
        self._prepare(path.parent)
        record = {"format": FORMAT, "key": key, "inputs": inputs, "result": result,
                  "elapsed_s": float(elapsed_s)}
        text = json.dumps(record, sort_keys=True, indent=1, allow_nan=False) + "\n"
        try:
            with atomic_path(path) as tmp:
                with open(tmp, "w", encoding="utf-8") as fh:
                    fh.write(text)
        except OSError as exc:
            raise AudioFileError(f"map cache {self.folder}: cannot write {path.name}: "
                                 f"{exc}") from None
        return path

    def count(self) -> int:
        """Cells stored (finished files only)."""
        if not self.folder.is_dir():
            return 0
        return sum(1 for p in self.folder.glob("??/*.json") if not p.name.startswith("."))

    def _prepare(self, folder: Path) -> None:
        if not self._ready:
            if self.folder.exists() and not self.folder.is_dir():
                raise AudioFileError(f"map cache {self.folder} exists and is not a folder")
            self._ready = True
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise AudioFileError(f"map cache {self.folder}: cannot create a folder: "
                                 f"{exc}") from None
