"""Writing renders and probes: atomically, so a failed write leaves nothing behind.

Every file is written to a temporary name in the destination folder and renamed
when complete; on any error the temporary file is removed.
"""

from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from ..errors import AudioFileError

FORMATS = {".wav": "WAV", ".flac": "FLAC"}
SUBTYPES = {"pcm16": "PCM_16", "pcm24": "PCM_24", "float32": "FLOAT"}


def check_output_path(path: str, allowed=FORMATS) -> Path:
    p = Path(path)
    if p.suffix.lower() not in allowed:
        raise AudioFileError(f"output {path}: unknown extension {p.suffix or '(none)'}; "
                             f"allowed: {', '.join(allowed)}")
    folder = p.parent if str(p.parent) else Path(".")
    if not folder.is_dir():
        raise AudioFileError(f"output {path}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise AudioFileError(f"output {path}: folder {folder} is not writable")
    if p.is_dir():
        raise AudioFileError(f"output {path} is a folder")
    return p


@contextmanager
def atomic_path(path: Path):
    """Yield a temporary path beside ``path``; rename it to ``path`` on success."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part" + path.suffix,
                               dir=path.parent if str(path.parent) else ".")
    os.close(fd)
    # mkstemp makes the file private (0600); a render should get the usual mode.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def write_audio(path: str, samples: np.ndarray, sample_rate_hz: float,
                subtype: str = "pcm24") -> Path:
    import soundfile as sf

    p = check_output_path(path)
    fmt = FORMATS[p.suffix.lower()]
    if subtype not in SUBTYPES:
        raise AudioFileError(f"sample format {subtype!r} unknown; allowed: {', '.join(SUBTYPES)}")
    if fmt == "FLAC" and subtype == "float32":
        raise AudioFileError(f"output {path}: FLAC cannot hold float32 samples; use .wav "
                             f"or pcm24")
    data = np.asarray(samples, dtype=np.float32 if subtype == "float32" else np.float64)
    try:
        with atomic_path(p) as tmp:
            sf.write(tmp, data, int(sample_rate_hz), subtype=SUBTYPES[subtype], format=fmt)
    except (OSError, RuntimeError) as exc:
        raise AudioFileError(f"output {path}: cannot write: {exc}") from None
    return p


def write_probe(path: str, arrays: dict) -> Path:
    p = check_output_path(path, {".npz": "NPZ"})
    try:
        with atomic_path(p) as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, **{k: v for k, v in arrays.items() if v is not None})
    except OSError as exc:
        raise AudioFileError(f"probe {path}: cannot write: {exc}") from None
    return p
