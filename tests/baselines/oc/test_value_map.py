"""``pgbaselines oc-value`` writes the heatmap, the trajectory plot and the stats (tiny settings); the
heatmap's slice is stated and checked."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("pgbaselines.envs.car_nav")

from pgbaselines.baselines.oc.commands import oc_value_command
from pgbaselines.core.config_tools import ConfigError


def test_oc_value_command_writes_plots(tmp_path):
    over = {"n_starts": 6, "terminal_samples": 50, "steps": 200, "n_workers": 1, "horizon": 25, "acceptance_paths": 3,
            "cache_dir": str(tmp_path / "cache"), "slice": "theta=0.5", "resolution": 31}
    stats = oc_value_command("pgbaselines/CarNav-v1", over, tmp_path / "out")
    for name in ("value_heatmap.png", "mpc_trajectories.png", "stats.json"):
        assert (tmp_path / "out" / name).stat().st_size > 1000 or name == "stats.json"
    assert json.loads((tmp_path / "out" / "stats.json").read_text())["cache_key"] == stats["cache_key"]
    assert stats["slice"]["theta"] == 0.5
    check = stats["acceptance"]
    assert isinstance(check["passed"], bool) and check["start_paths"] == 3
    assert check["passed"] == (not check["failing"])
    assert stats["slice_caption"] == "theta = 0.5"
    with pytest.raises(ConfigError, match="slice: 'v' is not a non-position state of this V_oc; valid: theta"):
        oc_value_command("pgbaselines/CarNav-v1", {**over, "slice": "v=1"}, tmp_path / "out2")
    assert not (tmp_path / "out2").exists()  # the name is checked before --out is made


def test_heatmap_takes_the_best_heading_where_the_slice_leaves_it_free(tmp_path):
    """Unsliced, each cell shows the best of the heading samples: at least the value of any one
    heading, and equal to the maximum over the sampled headings."""
    import numpy as np

    from pgbaselines.baselines.oc.pipeline import build_or_load
    from pgbaselines.baselines.oc.value_map import HEADING_SAMPLES, slice_caption, value_grid
    from pgbaselines.envs import task_spec_of

    task = task_spec_of("pgbaselines/CarNav-v1")
    b = build_or_load(task, {"n_starts": 6, "steps": 200, "n_workers": 1, "horizon": 25, "acceptance_paths": 3,
                     "cache_dir": str(tmp_path / "cache"), "progress": False})
    _, _, best = value_grid(b.value, task, cells=9)
    per_heading = [value_grid(b.value, task, {"theta": float(a)}, cells=9)[2]
                   for a in np.linspace(-np.pi, np.pi, HEADING_SAMPLES, endpoint=False)]
    np.testing.assert_allclose(best, np.max(per_heading, axis=0))
    assert slice_caption(b.value, task) == f"theta at the best of {HEADING_SAMPLES} values per cell"
