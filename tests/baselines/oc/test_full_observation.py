"""``inputs = "full_observation"``: rays recomputed at OC states equal the env's own sensor."""

from __future__ import annotations

import numpy as np
import pytest

from pgbaselines.baselines.oc.fit import ValueFunction, observations_from_states


@pytest.mark.parametrize("module, cls, state", [
    ("car_nav", "CarNavEnv", {"x": 1.2, "y": -2.0, "theta": 0.7}),
    ("quad_trap", "QuadTrapEnv", {"x": -1.0, "v_x": 0.3, "z": 3.0, "v_z": -0.2, "psi": 0.2, "omega": 0.1}),
])
def test_rays_match_env(module, cls, state):
    mod = pytest.importorskip(f"pgbaselines.envs.{module}")
    env = getattr(mod, cls)()
    obs, _ = env.reset(seed=0, options={"state": state})
    names = tuple(state)
    ours = observations_from_states(env.task_spec, names, np.array([list(state.values())]))[0]
    np.testing.assert_allclose(ours, obs, rtol=1e-5, atol=1e-5)


def test_full_observation_build(car, tmp_path):
    from pgbaselines.baselines.oc.pipeline import build_or_load

    if car.ray_heading_index is None:
        pytest.skip("hand-made TaskSpec has no ray convention")
    b = build_or_load(car, {"inputs": "full_observation", "n_starts": 6, "terminal_samples": 50, "steps": 200,
                    "n_workers": 1, "horizon": 25, "cache_dir": str(tmp_path)})
    obs = observations_from_states(car, ("x", "y", "theta"), np.array([[0.0, -3.0, 1.0], [3.0, 3.0, 0.0]]))
    np.testing.assert_allclose(b.value(obs), b.value.of_states(np.array([[0.0, -3.0, 1.0], [3.0, 3.0, 0.0]])))
    # a reloaded V_oc carries no TaskSpec: of_states needs one passed or attached
    reloaded = ValueFunction.from_state_dict(b.value.state_dict())
    with pytest.raises(ValueError, match="pass the TaskSpec"):
        reloaded.of_states(np.array([[0.0, -3.0, 1.0]]))
    reloaded.attach_task(car)
    np.testing.assert_allclose(reloaded.of_states(np.array([[0.0, -3.0, 1.0]])), b.value(obs[:1]))
