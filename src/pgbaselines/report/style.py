"""Colours, figure creation and byte-stable PNG saving shared by every report figure.

One palette keyed by baseline name, so a baseline has the same colour in every figure of every
report: the paper drew PPO with the OC baseline in blue and without it in red (its Fig. 8), so
``oc`` is blue and ``vpi`` red. Names the palette does not know get the next free colour in
alphabetical order of those names (deterministic for a given run).

Figures are built with ``matplotlib.figure.Figure`` (no pyplot, so no global backend or figure
state is touched inside a process that also trains) and saved with the PNG ``Software``
metadata removed, which makes the bytes a function of the drawing alone.
"""

from __future__ import annotations

import io
from collections.abc import Iterable
from pathlib import Path

from matplotlib.figure import Figure

from pgbaselines.core.atomic_io import atomic_write_bytes

BASELINE_COLORS: dict[str, str] = {
    "vpi": "#d62728",  # red: plain PPO (paper: "w/o OC")
    "oc": "#1f77b4",  # blue: the paper's method
    "stein": "#2ca02c",  # green
    "qprop": "#9467bd",  # purple
}
EXTRA_COLORS = ("#ff7f0e", "#8c564b", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f", "#393b79", "#637939")
OUTCOME_STYLE = {  # marker of a trajectory's end, by outcome
    "success": ("*", "goal"),
    "trap": ("v", "trap"),
    "collision": ("X", "collision"),
    "timeout": ("o", "timeout"),
}
DPI = 110
FIGURES_DIR = "figures"  # the report folder's figures, linked from report.md
PNG_METADATA = {"Software": None}


def palette(names: Iterable[str]) -> dict[str, str]:
    """Colour of every name: the fixed ones first, unknown names in sorted order after."""
    names = list(dict.fromkeys(names))
    out = {n: BASELINE_COLORS[n] for n in names if n in BASELINE_COLORS}
    unknown = sorted(n for n in names if n not in BASELINE_COLORS)
    for i, name in enumerate(unknown):
        out[name] = EXTRA_COLORS[i % len(EXTRA_COLORS)]
    return out


def new_figure(width: float, height: float) -> Figure:
    """A figure with the report's defaults (readable fonts at 100 % zoom)."""
    fig = Figure(figsize=(width, height), layout="constrained")
    return fig


def style_axes(ax: object) -> None:
    ax.grid(True, alpha=0.3, linewidth=0.6)  # type: ignore[attr-defined]
    ax.tick_params(labelsize=9)  # type: ignore[attr-defined]


def save_figure(fig: Figure, path: Path) -> Path:
    """Write ``fig`` as PNG atomically, without timestamps or software strings."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=DPI, metadata=PNG_METADATA)
    atomic_write_bytes(path, buffer.getvalue())
    return path
