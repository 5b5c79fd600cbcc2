"""Committed reports stay small as seeds grow: every report folder under ``reports/`` (one holding
a report.md or compare.md) is at most 5 MB with everything below it. Per-trial series stay in the
run folder; a report keeps what its tables and figures need (``cell_curves.csv.gz``)."""

from __future__ import annotations

from pathlib import Path

import pytest

REPORTS = Path(__file__).resolve().parents[1] / "reports"
MAX_BYTES = 5_000_000  # [B] per report folder, its sub-folders included
FOLDERS = sorted({p.parent for name in ("report.md", "compare.md") for p in REPORTS.rglob(name)})


def _size(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file() and not p.is_symlink())


def test_there_are_committed_reports_to_check():
    assert len(FOLDERS) >= 5, FOLDERS


@pytest.mark.parametrize("folder", FOLDERS, ids=lambda p: p.relative_to(REPORTS).as_posix())
def test_a_committed_report_is_at_most_5_mb(folder: Path):
    size = _size(folder)
    assert size <= MAX_BYTES, f"{folder.relative_to(REPORTS)}: {size / 1e6:.2f} MB > {MAX_BYTES / 1e6:.0f} MB"
