"""The suite's one write path: every file it writes goes through here, atomically, never
through a symbolic link, and never from a worker whose parent died.

Used by the run store (``pgbaselines.run.store``: config.json, result.json, CSVs, the lock),
the report, tuning and calibration outputs, figures and the OC cache
(``pgbaselines.baselines.oc.cache``: one folder per entry); ``tests/test_layout.py`` fails if
other code writes files another way. It lives in ``core``, the floor below ``envs`` that every
layer imports and that imports none of them.

Atomic: the new content goes into a temporary file (or folder) in the destination's own folder —
the same file system, so ``os.replace`` is one atomic rename — is flushed and fsync'ed, gets the
mode a plain ``open()`` would have given it under the process umask (``tempfile`` creates 0600
files and 0700 folders, which would hide them from the group or other users of a shared
folder), and is renamed into place. On any error the temporary file or folder is removed. The
one exception is ``append_text`` (a trial's progress.csv, one row per iteration, watched while
it grows): those files are complete only once the trial's result.json exists, which is atomic.

No links: a command names its output roots (``output_root``: the run folder, the report
folder, …); a write refuses a symbolic link at the target or at any folder between the
innermost root holding it and the target (``ConfigError`` naming the link), so nothing placed
in a run folder can redirect a write outside it. The root itself may be a link: the user chose it.

No orphans: a worker process calls ``exit_with_parent``; if its parent dies (``kill -9``) the
kernel kills it (Linux ``PR_SET_PDEATHSIG``), and every write first checks that the parent is
still the one it started under, so an orphan never writes after the parent's lock is gone.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import os
import shutil
import signal
import stat
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from pgbaselines.core.errors import ConfigError

_roots: list[str] = []
_parent: int | None = None


# ---- output roots and links ----------------------------------------------------------------
@contextlib.contextmanager
def output_root(*folders: Path) -> Iterator[None]:
    """Within the block, writes under any of ``folders`` refuse links below it."""
    added = [os.path.abspath(f) for f in folders]
    _roots.extend(added)
    try:
        yield
    finally:
        for f in added:
            _roots.remove(f)


def refuse_links(path: Path) -> None:
    """``ConfigError`` if ``path`` or a folder between its output root and it is a symbolic link.
    Without a root holding it, only ``path`` itself is checked."""
    target = os.path.abspath(path)
    holders = [r for r in _roots if target == r or target.startswith(r.rstrip(os.sep) + os.sep)]
    root = max(holders, key=len) if holders else os.path.dirname(target)
    level = target
    while len(level) > len(root):
        try:
            if stat.S_ISLNK(os.lstat(level).st_mode):
                raise ConfigError(f"{level} is a symbolic link; the suite never writes through a link: "
                                  "remove it (or make it a plain file or folder) and rerun")
        except (FileNotFoundError, NotADirectoryError):  # not there, or below a file: not a link either
            pass
        level = os.path.dirname(level)


def make_folder(path: Path) -> Path:
    """``path`` and its missing parents as plain folders (``mkdir -p`` that refuses links)."""
    _check_parent()
    refuse_links(path)
    Path(path).mkdir(parents=True, exist_ok=True)
    return Path(path)


def check_folder_target(path: Path, flag: str = "--out") -> None:
    """Refuse, before any work, a ``path`` that cannot become a folder of ours: a file there or
    on the way, or a nearest existing folder that is not writable (a long command fails at once,
    not after its work). Creates nothing."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{flag} {path} is a file; give a folder path")
    existing = path
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise ConfigError(f"{flag} {path}: {existing} is a file, not a folder; give a folder path")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ConfigError(f"{flag} {path}: {existing} is not writable; give a folder you can write")


# ---- workers that die with their parent -----------------------------------------------------
def exit_with_parent(parent_pid: int) -> None:
    """Call first in a worker process started by ``parent_pid``: the worker ends when the parent
    dies, and writes nothing once it has."""
    global _parent
    _parent = parent_pid
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            PR_SET_PDEATHSIG = 1
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    _check_parent()  # the parent may have died before the line above

    def watch() -> None:  # where the kernel cannot do it
        while True:
            time.sleep(1.0)
            _check_parent()

    threading.Thread(target=watch, daemon=True, name="exit-with-parent").start()


def _check_parent() -> None:
    if _parent is not None and os.getppid() != _parent:
        os._exit(1)  # orphaned: stop before writing (its trial is redone by a resume)


# ---- writes ---------------------------------------------------------------------------------
def _umask() -> int:
    """The process umask (``os.umask`` can only be read by setting it, so it is set back at once)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def _naming(path: Path) -> Iterator[None]:
    """An ``OSError`` raised inside names ``path`` (the file or folder being written) instead of
    the temporary name beside it, so the user's one-line error names what they gave."""
    try:
        yield
    except OSError as err:
        if err.errno is None:
            raise
        raise type(err)(err.errno, err.strerror, str(path)) from None


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file in the same folder, fsync'ed, mode
    0666 & ~umask, then ``os.replace`` (never half a file); creates missing parent folders."""
    path = Path(path)
    make_folder(path.parent)
    refuse_links(path)
    tmp: str | None = None
    try:  # from the temporary's creation on: a Ctrl-C in _naming's exit (Python code) leaves no litter
        with _naming(path):  # the error names the file asked for, not the temporary one
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        _check_parent()
        os.replace(tmp, path)
    except BaseException:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    """``atomic_write_bytes`` of ``text`` encoded as UTF-8."""
    atomic_write_bytes(path, text.encode())


def append_text(path: Path, text: str) -> None:
    """Append ``text`` to ``path`` (created if missing), never through a link (``O_NOFOLLOW``).
    Not atomic: only for files whose folder is marked complete by a later atomic write."""
    path = Path(path)
    make_folder(path.parent)
    refuse_links(path)
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_NOFOLLOW, 0o666)
    with os.fdopen(fd, "a", newline="") as fh:
        fh.write(text)


def move(source: Path, target: Path) -> None:
    """Rename ``source`` (a file or folder) to ``target`` in one ``os.replace``, creating the
    target's folders; refuses links on both sides."""
    refuse_links(source)
    make_folder(Path(target).parent)
    refuse_links(target)
    _check_parent()
    os.replace(source, target)


def remove_tree(path: Path) -> None:
    """Remove a folder written by the suite (a link is refused, not followed)."""
    refuse_links(path)
    _check_parent()
    shutil.rmtree(path)


def remove_empty_folder(path: Path) -> None:
    """Remove ``path`` if it is an empty folder (a link is refused); anything in it keeps it."""
    refuse_links(path)
    _check_parent()
    path = Path(path)
    if path.is_dir() and not any(path.iterdir()):
        path.rmdir()


def remove_file(path: Path) -> None:
    """Remove a file if it is there (a link is refused)."""
    refuse_links(path)
    _check_parent()
    Path(path).unlink(missing_ok=True)


@contextlib.contextmanager
def locked_file(path: Path, blocking: bool = True, remove: bool = False) -> Iterator[int]:
    """Hold an exclusive OS lock (``flock``) on ``path`` (created if missing, never through a
    link) for the block; the kernel releases it when the holder dies, even by ``kill -9``.
    ``blocking=False`` raises ``BlockingIOError`` at once if another process holds it.
    ``remove`` deletes the file at the end (still locked, so no litter is left); a process that
    locked a file since removed (its inode is no longer at ``path``) tries again."""
    make_folder(Path(path).parent)
    while True:
        refuse_links(path)
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o666 & ~_umask())
        except OSError as err:
            refuse_links(path)
            hint = ("; the folder is read-only: copy it somewhere writable (every command that reads a run "
                    "folder takes its lock)" if err.errno in (errno.EROFS, errno.EACCES) else "")
            raise ConfigError(f"cannot open the lock file {path}: {err.strerror or err}{hint}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
            try:
                same = os.stat(path, follow_symlinks=False).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
        except BaseException:
            os.close(fd)
            raise
        if same:
            break
        os.close(fd)  # the holder before us removed it: lock the file now at ``path``
    try:
        yield fd
    finally:
        if remove:
            with contextlib.suppress(OSError):
                os.unlink(path)
        os.close(fd)  # closing releases the lock


@contextlib.contextmanager
def atomic_folder(final: Path) -> Iterator[Path]:
    """Build the folder ``final`` atomically: yields a private temporary folder beside it to fill
    (write its files with ``atomic_write_bytes``/``atomic_write_text``, so each is fsync'ed with the
    umask's mode); when the block ends without an error the folder gets mode 0777 & ~umask and is
    moved to ``final`` with one ``os.replace``. If ``final`` is by then a non-empty folder (another
    writer finished first) that one is kept and the new one is removed; on an error in the block
    the new one is removed and the error propagates."""
    final = Path(final)
    make_folder(final.parent)
    refuse_links(final)
    with _naming(final):
        tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", dir=final.parent))
    try:
        with output_root(final.parent):
            yield tmp
        tmp.chmod(0o777 & ~_umask())
        _check_parent()
        try:
            os.replace(tmp, final)
        except OSError:
            if not final.is_dir():
                raise
            shutil.rmtree(tmp, ignore_errors=True)  # a complete folder is already there
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _remove_abandoned_builds(final: Path) -> None:
    """Remove the half-built ``.<name>.new.<pid>.*`` folders beside ``final`` whose process is gone
    (a build killed with SIGKILL had no chance to clean up); a build whose process lives is left."""
    for folder in final.parent.glob(f".{final.name}.new.*"):
        pid = folder.name[len(f".{final.name}.new."):].split(".", 1)[0]
        if not pid.isdigit() or folder.is_symlink() or not folder.is_dir():
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            shutil.rmtree(folder, ignore_errors=True)
        except (PermissionError, OverflowError):
            continue  # alive under another user, or not a pid: leave it


@contextlib.contextmanager
def replaced_folder(final: Path, marker: str) -> Iterator[Path]:
    """Build a new version of the folder ``final`` beside it and swap it in only when the block
    completes: an interrupted or failed build leaves the old folder as it was. The old one is
    renamed aside, the new one renamed in, then the old one removed (a reader sees one or the
    other whole, or for an instant neither). An existing ``final`` must be empty or hold the
    file ``marker`` (an earlier build): a folder of anything else is refused, never replaced."""
    final = Path(final)
    refuse_links(final)
    for folder, dirs, files in os.walk(final):  # a link planted in the old version is named, not kept
        for name in (*dirs, *files):
            refuse_links(Path(folder) / name)
    if final.exists() and (not final.is_dir() or (any(final.iterdir()) and not (final / marker).is_file())):
        raise ConfigError(f"{final} exists and is not an earlier output of this command (no {marker}); "
                          "give a new or empty folder")
    make_folder(final.parent)
    _remove_abandoned_builds(final)
    with _naming(final):
        tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.new.{os.getpid()}.", dir=final.parent))
    try:
        with output_root(tmp):
            yield tmp
        tmp.chmod(0o777 & ~_umask())
        _check_parent()
        old = final.with_name(f".{final.name}.old.{os.getpid()}")
        if final.exists():
            os.replace(final, old)
        os.replace(tmp, final)
        shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def save_png(fig: Any, path: Path, **savefig_kwargs: Any) -> Path:
    """A matplotlib figure as the PNG file ``path`` (rendered in memory, written atomically);
    ``path`` must end in ``.png`` and must not be a folder."""
    import io

    path = Path(path)
    if path.suffix.lower() != ".png" or path.is_dir():
        raise ConfigError(f"{path}: give the path of a .png file to write (e.g. map.png), not "
                          f"{'a folder' if path.is_dir() else 'a ' + (path.suffix or 'suffix-less') + ' file'}")
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", **savefig_kwargs)
    atomic_write_bytes(path, buffer.getvalue())
    return path
