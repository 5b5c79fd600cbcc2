"""Atomic writes of files and folders: a reader sees the old version or the whole new one, never half.

Used by the run store (``pgbaselines.run.store``: config.json, result.json, CSVs, the report's
files) and by the OC cache (``pgbaselines.baselines.oc.cache``: one folder per entry). It lives
in ``envs`` for the reason ``config_tools`` does: ``envs`` is the bottom layer, which both
``baselines`` and ``benchmark`` import and which imports nothing of theirs (``baselines`` must not
import ``benchmark``), so this is the one place both layers can share.

How: the new content goes into a temporary file (or folder) in the destination's own folder — the
same file system, so ``os.replace`` is one atomic rename — is flushed and fsync'ed, gets the mode
a plain ``open()`` would have given it under the process umask (``tempfile`` creates 0600 files
and 0700 folders, which would hide them from the group or other users of a shared folder), and is
renamed into place. On any error the temporary file or folder is removed.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path


def _umask() -> int:
    """The process umask (``os.umask`` can only be read by setting it, so it is set back at once)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file in the same folder, fsync'ed, mode
    0666 & ~umask, then ``os.replace`` (never half a file); creates missing parent folders."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    """``atomic_write_bytes`` of ``text`` encoded as UTF-8."""
    atomic_write_bytes(path, text.encode())


@contextlib.contextmanager
def atomic_folder(final: Path) -> Iterator[Path]:
    """Build the folder ``final`` atomically: yields a private temporary folder beside it to fill
    (write its files with ``atomic_write_bytes``/``atomic_write_text``, so each is fsync'ed with the
    umask's mode); when the block ends without an error the folder gets mode 0777 & ~umask and is
    moved to ``final`` with one ``os.replace``. If ``final`` is by then a non-empty folder (another
    writer finished first) that one is kept and the new one is removed; on an error in the block
    the new one is removed and the error propagates."""
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", dir=final.parent))
    try:
        yield tmp
        tmp.chmod(0o777 & ~_umask())
        try:
            os.replace(tmp, final)
        except OSError:
            if not final.is_dir():
                raise
            shutil.rmtree(tmp, ignore_errors=True)  # a complete folder is already there
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
