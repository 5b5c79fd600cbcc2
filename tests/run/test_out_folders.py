"""Where ``--out`` may lie, checked without running anything: new, empty, a run folder or what an
interrupted first invocation leaves are taken; a folder of other files, and a report among the
trials of its run folder, are refused in one line."""

from __future__ import annotations

from pathlib import Path

import pytest

from pgbaselines.core.config_tools import ConfigError
from pgbaselines.run.out_folders import refuse_foreign, refuse_report_in_trials


def _files(folder: Path, *names: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for name in names:
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_text("x")
    return folder


@pytest.mark.parametrize("names", [(), (".lock",), (".lock", ".lock.json"), ("experiment.toml", "anything")])
def test_new_empty_run_folders_and_lock_leftovers_are_taken(names, tmp_path):
    refuse_foreign(tmp_path / "new")  # not there yet
    refuse_foreign(_files(tmp_path / "out", *names))


def test_the_callers_leftovers_are_taken_and_nothing_else(tmp_path):
    out = _files(tmp_path / "out", "studies.db", "studies.db-journal")
    refuse_foreign(out, leftovers=["studies.db", "studies.db-journal"])
    with pytest.raises(ConfigError, match=r"other files \(studies.db, studies.db-journal\)"):
        refuse_foreign(out)


def test_a_folder_of_other_files_is_refused_naming_three_and_the_count(tmp_path):
    out = _files(tmp_path / "out", "a.txt", "b.txt", "c.txt", "d.txt", "e/f.txt", ".lock")
    with pytest.raises(ConfigError) as err:
        refuse_foreign(out)
    assert "(a.txt, b.txt, c.txt and 2 more)" in str(err.value) and "new or empty folder" in str(err.value)


def _run(tmp: Path) -> Path:
    return _files(tmp / "run", "experiment.toml", "run.json", "CarNav-v1/vpi/seed-0/config.json")


@pytest.mark.parametrize("out", ["report", "other/deeper", "../elsewhere", "QuadTrap-v1-notes"])
def test_a_report_beside_the_trials_is_taken(out, tmp_path):
    run = _run(tmp_path)
    refuse_report_in_trials(run, run / out)


@pytest.mark.parametrize("out", ["CarNav-v1/r", "CarNav-v1/vpi/seed-0/r", "damaged/r", "CarNav-v1/vpi/../x"])
def test_a_report_among_the_trials_is_refused(out, tmp_path):
    run = _run(tmp_path)
    with pytest.raises(ConfigError, match="lies inside the trials of"):
        refuse_report_in_trials(run, run / out)
