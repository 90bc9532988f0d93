"""The smoothed state expert: fixed nudges, the medoid, and that it stays a function of the state."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from policy.pushl.env import PushLEnv
from policy.pushl.expert_smoothed import (
    ANGLE_ARM,
    SmoothedExpert,
    SmoothedExpertConfig,
    medoid_index,
    nudge_offsets,
    nudge_snapshot,
)
from policy.pushl.expert_state import StateExpert
from policy.pushl.policy import load_expert


def test_offsets_scale_angles_by_the_lever_arm():
    z = nudge_offsets(2.0, np.random.default_rng(0), 4000)
    assert z.shape == (4000, 8)
    sd = z.std(axis=0)
    assert np.allclose(sd[[0, 1, 3, 4, 6, 7]], 2.0, rtol=0.06)
    assert np.allclose(sd[[2, 5]], 2.0 / ANGLE_ARM, rtol=0.06)
    assert not np.any(nudge_offsets(0.0, np.random.default_rng(0), 3))
    with pytest.raises(ValueError, match="eps"):
        nudge_offsets(-1.0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="eps"):
        nudge_offsets(float("nan"), np.random.default_rng(0))


def test_nudge_snapshot_moves_poses_and_pusher_not_velocities():
    snap = tuple(float(i) for i in range(16))
    off = np.arange(1.0, 9.0)
    out = np.array(nudge_snapshot(snap, off)) - np.array(snap)
    assert out.tolist() == [1, 2, 3, 0, 0, 0, 4, 5, 6, 0, 0, 0, 7, 8, 0, 0]
    assert nudge_snapshot(snap, np.zeros(8)) == snap


def test_medoid_picks_the_plan_of_the_majority_and_breaks_ties_low():
    a = np.zeros((4, 2))
    plans = [a + 30.0, a, a + 1.0, a + 3.0, a + 2.0]  # the first plan is an outlier
    assert medoid_index(plans, 4) == 4  # the median of 0, 1, 2, 3, 30
    assert medoid_index([a, a.copy(), a + 1.0], 4) == 0
    assert medoid_index([a[:1] + 1.0, a + 1.0, a + 5.0], 4) == 0  # a short plan is padded: equal to plan 1
    with pytest.raises(ValueError, match="no plans"):
        medoid_index([], 4)


def _mid_episode_env(seed: int = 1000, steps: int = 24) -> PushLEnv:
    env = PushLEnv()
    env.reset(seed=seed)
    ex = StateExpert()
    ex.reset()
    for _ in range(steps):
        env.step(ex.act(env.observation(), env))
    return env


def test_zero_samples_is_the_state_expert():
    env = _mid_episode_env()
    sm = SmoothedExpert(SmoothedExpertConfig(samples=0))
    sm.reset()
    ref = StateExpert()
    ref.reset()
    assert np.array_equal(np.asarray(sm.plan_from(env)), np.asarray(ref.plan_from(env)))


def test_plan_is_a_medoid_of_state_expert_plans_and_has_no_memory():
    env = _mid_episode_env()
    snap = env.save()
    cfg = SmoothedExpertConfig(samples=4, smooth_eps=2.0)
    sm = SmoothedExpert(cfg)
    sm.reset()
    P = np.asarray(sm.plan_from(env))
    k = sm.chosen
    # the chosen plan is the state expert's plan from the chosen nudge of the state
    src = PushLEnv()
    src.restore(nudge_snapshot(snap, sm.offsets[k]), fresh=True)
    ref = StateExpert(dataclasses.replace(cfg))
    ref.reset()
    assert np.allclose(P, np.asarray(StateExpert.plan_from(ref, src if k else env)), atol=1e-9)
    # the same state after planning elsewhere gives the same plan (no memory)
    sm.plan_from(_mid_episode_env(1001, 12))
    assert np.array_equal(np.asarray(sm.plan_from(env)), P)
    assert env.save() == snap  # the episode's env is not stepped


def test_loader_gives_the_smoothed_expert_with_its_schedule():
    ex = load_expert("expert-smoothed", replan_every=2)
    assert isinstance(ex, SmoothedExpert) and ex.cfg.replan_every == 2 and len(ex.offsets) == 9
    with pytest.raises(ValueError, match="samples"):
        SmoothedExpert(SmoothedExpertConfig(samples=-1))
