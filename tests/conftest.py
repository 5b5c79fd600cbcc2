"""Shared test settings (one torch thread) and helpers."""

import csv
from pathlib import Path

import pytest
import torch

from pgbaselines.run.trial import WALL_TIME_COLUMNS

torch.set_num_threads(1)


@pytest.fixture
def csv_numbers():
    """Rows of a trial CSV without its wall-time columns (the part a rerun must reproduce)."""

    def read(path: Path) -> list[dict[str, str]]:
        with path.open() as fh:
            return [{k: v for k, v in row.items() if k not in WALL_TIME_COLUMNS} for row in csv.DictReader(fh)]

    return read
