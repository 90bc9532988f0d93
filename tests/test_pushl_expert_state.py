"""The state-consistent Push-L expert: its plans are a function of the simulator state."""

from __future__ import annotations

import numpy as np
import pytest

import policy.pushl.env as env_module
from policy.pushl.env import PushLEnv
from policy.pushl.evaluate import run_episode
from policy.pushl.expert_state import PD_LAG_S, StateExpert, StateExpertConfig
from policy.pushl.policy import Replanned, load_expert, load_policy
from s2r.core.errors import S2RError


def _states_along(seed: int, steps: int, picks: tuple[int, ...]) -> dict[int, tuple]:
    """Snapshots (positions and velocities) of an expert episode at the given steps."""
    env, pol = PushLEnv(), StateExpert()
    obs, _ = env.reset(seed=seed)
    pol.reset()
    out = {}
    for t in range(steps):
        if t in picks:
            out[t] = env.save()
        obs, _, done, _, _ = env.step(pol.act(obs, env))
        if done:
            break
    return out


def test_plan_depends_on_the_state_only() -> None:
    # the same simulator state gives the same targets, bit for bit, whatever the expert
    # did before (a fresh expert, one that just ran another episode, one mid-episode)
    snaps = _states_along(1000, 120, (9, 57, 101))
    assert len(snaps) == 3
    used = StateExpert()
    run_episode(used, seed=1003, max_steps=60)
    for t, snap in snaps.items():
        env = PushLEnv()
        env.restore(snap, fresh=True)
        fresh = StateExpert().plan_from(env)
        again = used.plan_from(env)
        assert len(fresh) >= 1
        assert np.array_equal(np.array(fresh), np.array(again)), f"step {t}"


def test_replanned_expert_gives_the_plans_first_targets() -> None:
    snap = _states_along(1001, 40, (33,))[33]
    env = PushLEnv()
    env.restore(snap, fresh=True)
    plan = np.array(StateExpert().plan_from(env))
    pol = load_expert("expert", replan_every=2)
    pol.reset()
    got = np.array([pol.act(None, env) for _ in range(2)])
    k = min(2, len(plan))
    assert np.allclose(got[:k], np.clip(plan[:k], 0, 512))


def test_pd_lag_is_the_simulations() -> None:
    # targets advancing 15 units a step: the last target lies PD_LAG_S * velocity ahead
    env = PushLEnv()
    env.reset(state=[100.0, 100.0, 0.0, 400.0, 100.0, 0.0, 100.0, 300.0])
    x = np.array([100.0, 300.0])
    for _ in range(15):
        x = x + [15.0, 0.0]
        env.step(x)
    s = env.save()
    p, v = np.array(s[12:14]), np.array(s[14:16])
    assert PD_LAG_S == pytest.approx(0.1596, abs=1e-4)
    assert np.allclose(x, p + PD_LAG_S * v, atol=1e-6)


def test_fast_simulate_is_bit_identical_to_the_public_api(monkeypatch) -> None:
    assert env_module._CP is not None  # pymunk's binding is found on this pymunk
    a = run_episode(StateExpert(), seed=1002, max_steps=60)
    monkeypatch.setattr(env_module, "_CP", None)
    b = run_episode(StateExpert(), seed=1002, max_steps=60)
    assert np.array_equal(a.states, b.states)
    assert np.array_equal(a.actions, b.actions)


@pytest.mark.parametrize("seed", [1000, 1013])
def test_memoryless_expert_solves_validation_seeds(seed: int) -> None:
    # 1013: the staging pose once alternated between re-planning calls (fixed by deriving it
    # from the state)
    r = run_episode(load_expert("expert"), seed=seed, max_steps=500)
    assert r.success is True
    assert r.steps < 500


def test_config_and_loader() -> None:
    assert StateExpertConfig().replan_every == 4
    assert isinstance(load_policy("expert"), StateExpert)
    assert isinstance(load_policy("expert-legacy", replan_every=4), Replanned)
    with pytest.raises(S2RError, match="--replan-every applies to the scripted experts"):
        load_policy("fixtures/policy/ours.pt", replan_every=4)
    with pytest.raises(S2RError, match="unknown expert"):
        load_expert("oracle")


def test_place_slack_keeps_phase_two_unless_a_placing_push_goes_on() -> None:
    from policy.pushl.expert import cog_world, target_poses
    from transforms.blocks import BLOCK_NAMES

    T = target_poses(False)
    tol = StateExpertConfig().place_pos_tol
    poses = T.copy()
    poses[1] = (120.0, 400.0, 0.0)  # the second block far off its corridor (coverage 0.58)
    g0 = cog_world(BLOCK_NAMES[0], T[0])
    poses[0, 0] += 1.5 * tol  # the first block 1.5 tolerances from its goal
    assert np.isclose(np.linalg.norm(cog_world(BLOCK_NAMES[0], poses[0]) - g0), 1.5 * tol)
    plan = (False, 0)
    shipped = StateExpert()
    slack = StateExpert(StateExpertConfig(place_slack=2.0))
    assert shipped.phase_from(poses, plan) == 1  # outside 1x: place it again
    assert slack.phase_from(poses, plan) == 2  # within 2x: go on to staging
    assert slack.phase_from(poses, plan, touching_first=True) == 1  # a placing push goes on
    poses[0, 0] += 1.0 * tol  # 2.5 tolerances: outside the slack as well
    assert slack.phase_from(poses, plan) == 1
    poses[0, 0] = T[0, 0]  # placed exactly
    assert shipped.phase_from(poses, plan, touching_first=True) == 2  # the shipped rule ignores contact
    assert slack.phase_from(poses, plan, touching_first=True) == 1


def test_expert_spec_overrides_config_fields() -> None:
    from policy.pushl.policy import expert_config, parse_expert_spec

    assert parse_expert_spec("expert") == ("expert", {})
    assert parse_expert_spec("expert:place_slack=2, backoff = 25") == ("expert", {"place_slack": 2.0, "backoff": 25.0})
    ex = load_expert("expert:place_slack=2,staging_distance=50", replan_every=2)
    assert (ex.cfg.place_slack, ex.cfg.staging_distance, ex.cfg.replan_every) == (2.0, 50.0, 2)
    assert load_expert("expert-smoothed:samples=3").cfg.samples == 3
    assert expert_config("expert:place_slack=2.5")["place_slack"] == 2.5
    assert expert_config("expert-legacy")["place_pos_tol"] == StateExpertConfig().place_pos_tol
    for spec, needle in (
        ("nope:place_slack=2", "unknown expert 'nope'"),
        ("expert:place_slak=2", "'place_slak' is not a numeric field of expert's config"),
        ("expert:replan_every=2", "'replan_every' is not a numeric field"),  # it has its own option
        ("expert:corridor_lat=2", "'corridor_lat' is not a numeric field"),  # a tuple field
        ("expert:place_slack=inf", "place_slack='inf': expected a finite number"),
        ("expert:place_slack", "'place_slack' is not FIELD=VALUE"),
        ("expert:place_slack=2,place_slack=3", "place_slack given twice"),
        ("expert-smoothed:samples=2.5", "samples='2.5': expected an integer"),
        ("expert-smoothed:samples=-1", "samples must be >= 0"),
        ("expert-legacy:place_slack=2", "the legacy planner takes no FIELD=VALUE options"),
    ):
        with pytest.raises(S2RError, match=None) as info:
            load_expert(spec)
        assert needle in str(info.value), (spec, str(info.value))
