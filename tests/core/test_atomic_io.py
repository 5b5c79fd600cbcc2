"""The one atomic write (core/atomic_io.py) of the run store and the OC cache."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from pgbaselines.core.atomic_io import atomic_folder, atomic_write_bytes, atomic_write_text, replaced_folder


@pytest.fixture
def umask_027():
    old = os.umask(0o027)
    try:
        yield
    finally:
        os.umask(old)


def test_files_and_folders_get_the_umask_mode_and_leave_no_temporary(tmp_path, umask_027) -> None:
    atomic_write_text(tmp_path / "sub" / "a.txt", "x")
    atomic_write_bytes(tmp_path / "sub" / "a.txt", b"y")  # replaces
    assert (tmp_path / "sub" / "a.txt").read_bytes() == b"y"
    assert (tmp_path / "sub" / "a.txt").stat().st_mode & 0o777 == 0o640
    with atomic_folder(tmp_path / "entry") as tmp:
        atomic_write_text(tmp / "f.json", "{}")
        assert not (tmp_path / "entry").exists()  # nothing is visible before the block ends
    assert (tmp_path / "entry").stat().st_mode & 0o777 == 0o750
    assert (tmp_path / "entry" / "f.json").stat().st_mode & 0o777 == 0o640
    assert sorted(p.name for p in tmp_path.iterdir()) == ["entry", "sub"]
    assert os.listdir(tmp_path / "sub") == ["a.txt"]


def test_a_finished_folder_is_kept_and_a_failed_one_leaves_nothing(tmp_path) -> None:
    with atomic_folder(tmp_path / "entry") as tmp:
        atomic_write_text(tmp / "first", "1")
    with atomic_folder(tmp_path / "entry") as tmp:  # another writer came second
        atomic_write_text(tmp / "second", "2")
    assert os.listdir(tmp_path / "entry") == ["first"]
    with pytest.raises(RuntimeError), atomic_folder(tmp_path / "other") as tmp:
        atomic_write_text(tmp / "half", "…")
        raise RuntimeError("killed half-way")
    assert sorted(os.listdir(tmp_path)) == ["entry"]


def test_a_report_build_killed_outright_is_cleaned_up_by_the_next(tmp_path) -> None:
    """A ``replaced_folder`` build whose process died without cleaning up (SIGKILL) is removed by
    the next build beside it; one whose process lives (here: this one) is left alone."""
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    abandoned = tmp_path / f".report.new.{dead.pid}.x1"
    live = tmp_path / f".report.new.{os.getpid()}.x2"
    for folder in (abandoned, live):
        folder.mkdir()
        (folder / "report.md").write_text("half\n")
    with replaced_folder(tmp_path / "report", marker="report.md") as new:
        atomic_write_text(new / "report.md", "whole\n")
    assert not abandoned.exists() and live.exists()
    assert (tmp_path / "report" / "report.md").read_text() == "whole\n"



@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux's /proc, where nothing can be created")
def test_a_failed_write_names_the_target_not_its_temporary() -> None:
    target = Path("/proc") / "pgbaselines-out"  # exists as a folder, refuses every new entry (root too)
    for write in (lambda p: atomic_write_text(p, "x"), lambda p: atomic_folder(p).__enter__(),
                  lambda p: replaced_folder(p, "marker").__enter__()):
        with pytest.raises(OSError) as err:
            write(target)
        assert err.value.filename == str(target)
