"""Files written whole or not at all: every file jaxgran writes goes through here.

Each writer writes to a temporary file with a unique name in the target's own folder (so two
processes writing the same file, e.g. two sweep workers storing one packing, never share a
temporary file), flushes it to disk, and renames it over the target (`os.replace`, atomic on
POSIX). A kill at any moment leaves either the previous file or the new one, never half of
one; a failed write removes its temporary file. The file keeps the mode the target had (a new
one gets what `open()` would give it), and a symbolic link at the target is replaced by the
file.
"""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from pathlib import Path


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _read_umask()

__all__ = ["replacing", "save_figure", "save_npz", "write_bytes", "write_text"]


@contextlib.contextmanager
def replacing(path: str | Path, suffix: str = ""):
    """A binary file handle whose contents replace `path` when the block ends without error.

    `suffix` is kept at the end of the temporary name (some writers choose the format by it).
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    try:
        # mkstemp makes the file private (0600); give it the mode the file had, or the mode
        # open() would give a new file (0666 less the umask), so output stays shareable
        try:
            mode = stat.S_IMODE(os.stat(path).st_mode)
        except FileNotFoundError:
            mode = 0o666 & ~_UMASK
        os.fchmod(fd, mode)
        with os.fdopen(fd, "wb") as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp)
        raise


def write_bytes(path: str | Path, data: bytes) -> None:
    """Replace `path` by `data`, atomically."""
    with replacing(path) as fh:
        fh.write(data)


def write_text(path: str | Path, text: str) -> None:
    """Replace `path` by `text` (UTF-8), atomically."""
    write_bytes(path, text.encode())


def save_npz(path: str | Path, arrays: dict) -> None:
    """`numpy.savez` of `arrays` to `path`, atomically."""
    import numpy as np

    with replacing(path, suffix=".npz") as fh:
        np.savez(fh, **arrays)


def save_figure(fig, path: str | Path, dpi: int) -> Path:
    """`fig.savefig` to `path` (format from its suffix), atomically. **Returns:** `path`."""
    path = Path(path)
    with replacing(path, suffix=path.suffix) as fh:
        fig.savefig(fh, dpi=dpi, format=path.suffix.lstrip(".") or None)
    return path
