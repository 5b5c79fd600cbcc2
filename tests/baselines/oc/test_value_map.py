"""``oc_value_command`` writes the heatmap, the trajectory plot and the stats (tiny settings)."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("pgbaselines.envs.car_nav")

from pgbaselines.baselines.oc.value_map import oc_value_command
from pgbaselines.envs.config_tools import ConfigError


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
    with pytest.raises(ConfigError, match="slice: 'v' is not a dubins3d state"):
        oc_value_command("pgbaselines/CarNav-v1", {**over, "slice": "v=1"}, tmp_path / "out")
