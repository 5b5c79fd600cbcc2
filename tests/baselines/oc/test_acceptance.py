"""The V_oc acceptance figures on hand-made paths and value functions (no solving)."""

from __future__ import annotations

import numpy as np
import pytest

from pgbaselines.baselines.oc.acceptance import MAX_START_ERROR_RATIO, acceptance, oc_state

NAMES = ("x", "v_x", "z", "v_z", "psi", "omega")


class _Value:
    """A stand-in V_oc: any function of the OC state."""

    def __init__(self, f):
        self.f = f

    def of_states(self, states, task=None):
        return np.array([self.f(s) for s in np.atleast_2d(states)])


def _paths(quad, n=6, steps=8, gamma=0.9):
    """Straight climbs from the start height (x spread): label 1000·γ^(steps−k) at knot k."""
    rng = np.random.default_rng(0)
    out = []
    for _ in range(n):
        cx, cz = quad.start.center
        x0 = oc_state(quad, NAMES, (cx + rng.uniform(-0.2, 0.2), cz))
        s = np.repeat(x0[None], steps + 1, axis=0)
        s[:, 2] += np.linspace(0.0, 6.0, steps + 1)  # z rises
        out.append((s, 1000.0 * gamma ** (steps - np.arange(steps + 1))))
    return out


def _exact(paths):
    """V = the label, looked up by height (the paths share their z grid)."""
    z = paths[0][0][:, 2] - paths[0][0][0, 2]
    v = paths[0][1]
    return lambda s, z0=paths[0][0][0, 2]: float(np.interp(s[2] - z0, z, v))


def test_exact_value_passes_and_figures_are_hand_computed(quad):
    paths = _paths(quad)
    check = acceptance(_Value(_exact(paths)), quad, NAMES, paths, asked=6)
    assert check["start_paths_solved"] == 6
    assert check["start_error_ratio"] == pytest.approx(0.0, abs=1e-6)
    assert check["progress_rank_corr"] == pytest.approx(1.0)
    labels = np.concatenate([v for _, v in paths])
    assert check["path_label_spread"] == pytest.approx(labels.std())
    # the trap lies below the start, where the exact V (clamped interpolation) is the start label
    assert check["passed"] == (check["v_trap"] < check["v_start"] and check["v_trap_approach"] < check["v_start"])


def test_offset_larger_than_the_spread_fails_figure_one(quad):
    paths = _paths(quad)
    spread = np.concatenate([v for _, v in paths]).std()
    exact = _exact(paths)
    biased = _Value(lambda s: exact(s) - 2.0 * spread)  # a constant bias of 2 label spreads
    check = acceptance(biased, quad, NAMES, paths, asked=6)
    assert check["start_error_ratio"] == pytest.approx(2.0, rel=1e-6) and not check["passed"]
    assert any(f.startswith("start_error_ratio") for f in check["failing"])
    assert check["start_error_ratio"] > MAX_START_ERROR_RATIO


def test_value_falling_along_the_path_fails_figure_two(quad):
    paths = _paths(quad)
    check = acceptance(_Value(lambda s: -s[2]), quad, NAMES, paths, asked=6)
    assert check["progress_rank_corr"] == pytest.approx(-1.0)
    assert any(f.startswith("progress_rank_corr") for f in check["failing"])


def test_value_rising_toward_the_trap_fails_figure_three(quad):
    paths = _paths(quad)
    trap_z = quad.trap.center[1]
    check = acceptance(_Value(lambda s: 1000.0 - 100.0 * abs(s[2] - trap_z)), quad, NAMES, paths, asked=6)
    assert check["v_trap"] > check["v_start"]
    assert any("v_trap" in f for f in check["failing"]) and not check["passed"]


def test_too_few_solved_start_paths_fail(quad):
    check = acceptance(_Value(lambda s: 0.0), quad, NAMES, _paths(quad, n=2), asked=24)
    assert not check["passed"] and "only 2 of 24" in check["failing"][0]


# ---- figures 4 (obstacle contrast) and 5 (coverage) -----------------------------------------------
def _zones(quad, inside_value=-400.0, free_value=600.0):
    """V = inside_value in the collision zones (the TaskSpec's rule), free_value elsewhere."""
    return _Value(lambda s: inside_value if quad.classify(np.array([[s[0], s[2]]]))[0] == 2 else free_value)


def test_obstacle_contrast_is_hand_computed(quad):
    from pgbaselines.baselines.oc.acceptance import MIN_OBSTACLE_CONTRAST, obstacle_points

    paths = _paths(quad)
    check = acceptance(_zones(quad), quad, NAMES, paths, asked=6, label_spread=250.0)
    assert len(check["obstacles"]) == len(quad.obstacles)
    for row in check["obstacles"]:
        assert row["v_center"] == row["v_margin_max"] == -400.0
        assert row["v_ring_mean"] == 600.0 and row["contrast"] == pytest.approx(1000.0 / 250.0)
    assert check["obstacle_contrast_min"] == pytest.approx(4.0)
    # every "inside" point collides, every ring point is free
    for k in range(len(quad.obstacles)):
        inside, ring = obstacle_points(quad, k)
        assert np.all(quad.classify(inside) == 2) and len(ring) > 0 and np.all(quad.classify(ring) == 0)
    # a V_oc flat across the obstacles fails figure 4
    flat = acceptance(_Value(lambda s: 600.0), quad, NAMES, paths, asked=6, label_spread=250.0)
    assert flat["obstacle_contrast_min"] == 0.0 < MIN_OBSTACLE_CONTRAST
    assert any(f.startswith("obstacle_contrast_min") for f in flat["failing"]) and not flat["passed"]


def test_coverage_share_and_the_rise_beyond_the_support(quad):
    from pgbaselines.baselines.oc.acceptance import MAX_BEYOND_RISE, coverage

    lo = np.array([-np.inf, -2.0, -np.inf, -2.0, -0.5, -3.0])
    hi = -lo
    probe = np.array([[1.0, 0.0, 2.0, 0.0, 0.0, 0.0],  # inside
                      [1.0, 3.0, 2.0, 0.0, 0.0, 0.0],  # v_x above
                      [1.0, 0.0, 2.0, -2.5, 0.0, 0.0],  # v_z below
                      [1.0, 1.0, 2.0, 1.0, 0.1, 2.0]])  # inside
    flat = _Value(lambda s: 500.0)
    out = coverage(flat, quad, probe, (lo, hi), spread=100.0)
    assert out["coverage_share"] == 0.5 and out["coverage_states"] == 4
    assert out["beyond_support_rise"] == 0.0
    # V rising with speed: at 0.25 support widths past v_x = +2 (v_x = 3) V is 10·3 = 30 above 10·2
    # … and at 4 widths (v_x = 18) 160 above: the largest rise over the spread 100 is 1.6
    rising = _Value(lambda s: 500.0 + 10.0 * abs(s[1]) + 10.0 * abs(s[3]))
    out = coverage(rising, quad, probe, (lo, hi), spread=100.0)
    assert out["beyond_support_rise"] == pytest.approx(10.0 * 4.0 * 4.0 / 100.0)
    assert out["beyond_support_rise"] > MAX_BEYOND_RISE
    check = acceptance(rising, quad, NAMES, _paths(quad), asked=6, label_spread=100.0, probe=probe, support=(lo, hi))
    assert any(f.startswith("coverage_share 0.50") for f in check["failing"])
    assert any(f.startswith("beyond_support_rise") for f in check["failing"])


def test_without_probe_states_the_coverage_figure_says_why(quad):
    check = acceptance(_zones(quad), quad, NAMES, _paths(quad), asked=6, label_spread=250.0, probe_note="no probe")
    assert np.isnan(check["coverage_share"]) and check["coverage_note"] == "no probe"
