"""What the report asks a baseline for its own figures (``Baseline.report_figures``), and what
it gets back. Plain data, so that a baseline draws without importing the report."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class FigureRequest:
    """One env of one report, for one baseline of the grid."""

    env_id: str
    grid_name: str  # the baseline's name in the experiment (an alias or the registered name)
    config: Any  # the baseline's resolved Config instance
    env_config: Any  # the env's resolved Config instance (None for a gymnasium id without one)
    trial_infos: tuple[Mapping[str, Any], ...]  # ``trial_info()`` of each complete trial, by seed
    out_dir: Path  # the report's figures folder
    file_slug: str  # a path-safe form of env_id for file names


@dataclass(frozen=True)
class BaselineFigure:
    """A figure drawn into ``FigureRequest.out_dir`` (``file``), or the reason it was not."""

    key: str  # short id, e.g. "voc"
    title: str
    file: str | None = None  # file name inside out_dir
    caption: str = ""
    skipped: str | None = None  # why nothing was drawn
