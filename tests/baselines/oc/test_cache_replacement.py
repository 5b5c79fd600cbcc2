"""An OC cache entry that verifies (checksums match) but cannot be loaded is replaced by the
rebuild, not rebuilt again on every run: here value.npz holds a pickle, which is never unpickled."""

from __future__ import annotations

import hashlib
import json
import pickle

from pgbaselines.baselines.oc.pipeline import build_value_function

MICRO = {"n_starts": 6, "terminal_samples": 50, "steps": 200, "n_workers": 1, "progress": False, "horizon": 25,
         "acceptance_paths": 2}


def test_an_entry_holding_a_pickle_is_replaced_once(car, tmp_path, capsys):
    cfg = {**MICRO, "cache_dir": str(tmp_path)}
    _, first = build_value_function(car, cfg)
    entry = tmp_path / first["cache_key"]
    hostile = pickle.dumps({"weights": "never unpickled"})
    (entry / "value.npz").write_bytes(hostile)
    manifest = json.loads((entry / "entry.json").read_text())
    manifest["files"]["value.npz"] = hashlib.sha256(hostile).hexdigest()  # the checksums still match
    (entry / "entry.json").write_text(json.dumps(manifest))
    _, second = build_value_function(car, cfg)
    assert second["cache_hit"] is False and "OC cache: entry" in capsys.readouterr().err
    assert (entry / "value.npz").read_bytes() != hostile  # replaced by the rebuild
    _, third = build_value_function(car, cfg)
    assert third["cache_hit"] is True
