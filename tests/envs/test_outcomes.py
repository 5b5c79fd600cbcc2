"""The outcome vocabulary (envs/outcomes.py): one set of names and one count for every layer."""

from __future__ import annotations

import math

import numpy as np

from pgbaselines.envs import outcomes as oc
from pgbaselines.envs import task_spec_of
from pgbaselines.envs.base import INFO_KEYS, step_infos
from pgbaselines.envs.outcomes import EPISODE_OUTCOMES, ended_as, outcome_rates, wall_contact_rates


def test_the_names_the_stored_files_are_read_by() -> None:
    assert [o.info_key for o in EPISODE_OUTCOMES] == ["is_success", "is_trap", "is_collision", "is_timeout"]
    assert [o.rate_column for o in EPISODE_OUTCOMES] == ["success_rate", "trap_rate", "collision_rate",
                                                         "timeout_rate"]
    assert [o.label for o in EPISODE_OUTCOMES] == ["goal", "trap", "collision", "timeout"]
    assert set(INFO_KEYS) == {o.info_key for o in EPISODE_OUTCOMES} | {o.reward_key for o in EPISODE_OUTCOMES}
    assert {o.code for o in EPISODE_OUTCOMES} == {oc.OUTCOME_GOAL, oc.OUTCOME_TRAP, oc.OUTCOME_COLLISION, None}


def test_step_infos_flag_and_pay_each_outcome() -> None:
    spec = task_spec_of("pgbaselines/QuadTrap-v1")
    assert spec is not None
    codes = np.array([oc.OUTCOME_NONE, oc.OUTCOME_GOAL, oc.OUTCOME_TRAP, oc.OUTCOME_COLLISION, oc.OUTCOME_NONE])
    infos = step_infos(spec, codes, np.array([False, False, False, False, True]))
    assert [ended_as(i) for i in infos[1:]] == [{o.name: o is want for o in EPISODE_OUTCOMES}
                                                for want in EPISODE_OUTCOMES]
    assert not any(ended_as(infos[0]).values())
    for info, o in zip(infos[1:], EPISODE_OUTCOMES, strict=True):
        assert info[o.reward_key] == spec.reward_of(o) and sum(info[k.reward_key] for k in EPISODE_OUTCOMES) == (
            spec.reward_of(o))
    assert (spec.reward_of(oc.SUCCESS), spec.reward_of(oc.TIMEOUT)) == (spec.goal_reward, spec.timeout_reward)


def test_outcome_rates_count_time_limit_ends_as_timeouts() -> None:
    infos = [{"is_success": True}, {"TimeLimit.truncated": True}, {"is_collision": True}, {}]
    assert outcome_rates(infos) == {"success": 0.25, "trap": 0.0, "collision": 0.25, "timeout": 0.25}
    assert all(math.isnan(v) for v in outcome_rates([]).values())


def test_wall_contact_rates_count_episodes_and_steps_only_where_the_env_counts_them() -> None:
    finals = [{"wall_contact_steps": 0}, {"wall_contact_steps": 3}, {"wall_contact_steps": 1},
              {"wall_contact_steps": 0, "wall_contact": False}]
    # 2 of 4 episodes touched a wall; (0 + 3 + 1 + 0) / 4 = 1 contact step per episode
    assert wall_contact_rates(finals) == {"wall_contact": 0.5, "wall_contact_steps": 1.0}
    assert wall_contact_rates([{"is_success": True}]) == {}  # an env without wall contacts: no keys
    assert wall_contact_rates([{"wall_contact_steps": 2}, {}]) == {}  # one episode uncounted: no rate
    assert wall_contact_rates([]) == {}
