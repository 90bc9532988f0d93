"""The frame of the block nearest the pusher (policy.pushl.block_frame) and the policies
that see their windows in it."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from policy.diffusion.config import PolicyConfig, UNetConfig
from policy.diffusion.model import DiffusionPolicyModel
from policy.diffusion.normalizer import Normalizer
from policy.pushl.block_frame import (
    _outline_distance,
    block_poses,
    GOAL_FEATURES,
    GOAL_SCALE,
    frame_features,
    from_frame_points,
    goal_features,
    pusher_frame,
    states_to_frame,
    to_frame_points,
    window_to_frame,
)
from policy.pushl.expert import target_poses
from policy.pushl.goal_distance import TILING_KEYPOINTS
from policy.pushl.task import observation_from_state
from s2r.core.errors import ConfigError
from transforms.blocks import BLOCK_NAMES, KEYPOINTS, goal_rectangle_centre, outline_at

coord = st.floats(60.0, 450.0)
angle = st.floats(-math.pi, math.pi)


def _state(p0, p1, pusher) -> torch.Tensor:
    """A Push-L observation (30,) of blocks at poses p0, p1 and the pusher at ``pusher``."""
    return torch.as_tensor(observation_from_state(np.r_[p0, p1, pusher]))


def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


@settings(max_examples=40, deadline=None)
@given(coord, coord, angle, coord, coord, angle, coord, coord)
def test_poses_come_back_from_the_keypoints_and_the_frame_block_sits_at_its_own_keypoints(u0, v0, a0, u1, v1, a1,
                                                                                          pu, pv):
    s = _state((u0, v0, a0), (u1, v1, a1), (pu, pv))
    P = block_poses(s[None])[0]
    assert np.allclose(P[:, :2].numpy(), [[u0, v0], [u1, v1]], atol=1e-7)
    assert abs(_wrap(float(P[0, 2]) - a0)) < 1e-9 and abs(_wrap(float(P[1, 2]) - a1)) < 1e-9
    j, pose = pusher_frame(s[None])
    f = states_to_frame(s[None, None], j, pose)[0, 0]
    # the frame block's keypoints come first and are its block-frame keypoints exactly
    assert np.allclose(f[:14].numpy().reshape(7, 2), KEYPOINTS[BLOCK_NAMES[int(j)]], atol=1e-7)
    # the pusher, turned back from the frame, is where it was
    back = from_frame_points(f[None, None, 28:30].double(), pose.double())[0, 0]
    assert np.allclose(back.numpy(), [pu, pv], atol=1e-7)


def test_the_frame_is_the_block_whose_outline_is_nearest_the_pusher():
    p0, p1 = (150.0, 150.0, 0.3), (350.0, 350.0, -1.0)
    for j, pose in enumerate((p0, p1)):
        corner = outline_at(BLOCK_NAMES[j], pose)[2]
        near = corner + np.array([18.0, 0.0])  # beside a corner of block j, far from the other
        jj, fp = pusher_frame(_state(p0, p1, near)[None])
        assert int(jj) == j and np.allclose(fp[0].numpy(), pose, atol=1e-7)


def test_moving_the_whole_scene_rigidly_changes_only_the_frame_features():
    p0, p1, pusher = (200.0, 220.0, 0.4), (330.0, 300.0, 2.0), (170.0, 250.0)
    s = _state(p0, p1, pusher)
    phi, shift = 0.7, np.array([25.0, -40.0])
    R = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
    moved = torch.as_tensor((s.numpy().reshape(15, 2) @ R.T + shift).reshape(30))
    win = torch.stack([s, s])[None]
    a, _, fa, _, ja = window_to_frame(win, torch.zeros(1, 3, 2))
    b, _, fb, _, jb = window_to_frame(torch.stack([moved, moved])[None], torch.zeros(1, 3, 2))
    assert torch.allclose(a, b, atol=1e-7)  # the same push, wherever the scene lies
    assert not torch.allclose(fa, fb) and abs(float(fb[0, 2]) - math.cos(_wrap(p0[2] + phi))) < 1e-9
    assert fa.shape == (1, 5) and float(fa[0, 4]) == -1.0 and ja.tolist() == jb.tolist() == [0]  # L0's frame


def test_a_block_frame_model_needs_the_frame_and_returns_world_actions():
    cfg = PolicyConfig(variant="ours-no-inv", frame="block", unet=UNetConfig(down_dims=(8, 16)))
    assert cfg.cond_dim == 2 * 30 + 5 and PolicyConfig().cond_dim == 60
    m = DiffusionPolicyModel(cfg)
    with pytest.raises(ConfigError, match="block frame"):
        m.plan(torch.zeros(1, 2, 30))
    # the plan's actions leave the model in the world: a read-out of (10, 0) in the frame is
    # 10 units along the frame block's x axis from its origin
    p0, p1, pusher = (200.0, 220.0, 0.4), (400.0, 400.0, 2.0), (170.0, 210.0)
    obs = torch.stack([_state(p0, p1, pusher)] * 2)[None].float()
    m.readout_actions = lambda out, sn, an, readout=None: torch.tensor([[[10.0, 0.0]] * cfg.T_a])
    norm = Normalizer(np.zeros(30), np.ones(30))
    acts = m.plan_actions(obs, norm, Normalizer(np.zeros(2), np.ones(2)), torch.Generator().manual_seed(0))
    want = np.array(p0[:2]) + 10.0 * np.array([math.cos(p0[2]), math.sin(p0[2])])
    assert acts.shape == (1, cfg.T_a, 2) and np.allclose(acts[0].numpy(), want, atol=1e-4)
    for bad, msg in ((dict(frame="table"), "expected one of world, block"),
                     (dict(frame="block", state_dim=20), "Push-L layout"),
                     (dict(frame="block", variant="ours", obs_global_cond=False), "obs_global_cond")):
        with pytest.raises(ConfigError, match=msg):
            PolicyConfig(**bad).validate()


def test_frame_points_round_trip():
    pose = torch.tensor([[100.0, 50.0, 1.2], [0.0, 0.0, -2.5]], dtype=torch.float64)
    pts = torch.randn(2, 4, 2, dtype=torch.float64) * 100
    assert torch.allclose(from_frame_points(to_frame_points(pts, pose), pose), pts)
    assert torch.allclose(to_frame_points(pose[:, None, :2], pose), torch.zeros(2, 1, 2, dtype=torch.float64))
    f = frame_features(torch.tensor([1, 0]), pose)
    assert f[:, 4].tolist() == [1.0, -1.0] and torch.allclose(f[0, :2], torch.tensor([100 / 256 - 1, 50 / 256 - 1],
                                                                                       dtype=torch.float64))


@pytest.mark.parametrize("swapped", [False, True])
def test_the_goal_error_is_zero_on_either_tiling_and_reads_a_shift_in_the_frame(swapped):
    T = target_poses(swapped)
    s = _state(T[0], T[1], (100.0, 100.0))
    j, pose = pusher_frame(s[None])
    assert goal_features(s[None], j, pose).abs().max().item() < 1e-9
    # the frame block 3 units off its slot along its own x axis: every one of its 7 keypoints
    # reads asinh(-3 / GOAL_SCALE) on the frame's u axis, 0 on v; the other block's read 0
    k = int(j)
    moved = np.array(T, float)
    moved[k, :2] += 3.0 * np.array([math.cos(T[k, 2]), math.sin(T[k, 2])])
    pusher = outline_at(BLOCK_NAMES[k], moved[k])[0] + np.array([0.0, -12.0])
    s2 = _state(moved[0], moved[1], pusher)
    j2, pose2 = pusher_frame(s2[None])
    assert int(j2) == k
    g = goal_features(s2[None], j2, pose2)[0].numpy().reshape(14, 2)
    assert g.shape == (14, 2) and GOAL_FEATURES == 28
    assert np.allclose(g[:7, 0], math.asinh(-3.0 / GOAL_SCALE), atol=1e-7) and np.allclose(g[:7, 1], 0.0, atol=1e-7)
    assert np.allclose(g[7:], 0.0, atol=1e-7)


@settings(max_examples=30, deadline=None)
@given(coord, coord, angle, coord, coord, angle, coord, coord)
def test_the_goal_error_is_unchanged_by_a_half_turn_about_the_goal_centre(u0, v0, a0, u1, v1, a1, pu, pv):
    s = _state((u0, v0, a0), (u1, v1, a1), (pu, pv))
    c = np.asarray(goal_rectangle_centre(), float)
    turned = torch.as_tensor((2.0 * c - s.numpy().reshape(15, 2)).reshape(30))
    # a tie (the pusher as near one outline as the other, e.g. blocks drawn on top of each
    # other) goes to L0, and rounding in the turned copy may break it the other way
    poses = block_poses(s[None]).double()
    d = [float(_outline_distance(to_frame_points(s[None, 28:].double(), poses[:, k]), k)) for k in range(2)]
    assume(abs(d[0] - d[1]) > 1e-6)
    j, pose = pusher_frame(s[None])
    jt, pose_t = pusher_frame(turned[None])
    assert int(j) == int(jt)
    assert torch.allclose(goal_features(s[None], j, pose), goal_features(turned[None], jt, pose_t), atol=1e-6)


def test_a_goal_conditioned_model_gets_28_more_condition_entries_and_needs_the_block_frame():
    cfg = PolicyConfig(variant="ours", frame="block", goal_condition=True, unet=UNetConfig(down_dims=(8, 16)))
    cfg.validate()
    assert cfg.cond_dim == 2 * 30 + 5 + 28
    win = torch.stack([_state((200.0, 220.0, 0.4), (330.0, 300.0, 2.0), (170.0, 250.0))] * 2)[None]
    feats = window_to_frame(win, goal=True)[2]
    assert feats.shape == (1, 5 + 28)
    assert torch.equal(feats[:, :5], window_to_frame(win)[2])
    m = DiffusionPolicyModel(cfg)
    norm = Normalizer(np.zeros(30), np.ones(30))
    acts = m.plan_actions(win.float(), norm, Normalizer(np.zeros(2), np.ones(2)), torch.Generator().manual_seed(0))
    assert acts.shape == (1, cfg.T_a, 2) and torch.isfinite(acts).all()
    with pytest.raises(ConfigError, match="goal_condition needs frame = 'block'"):
        PolicyConfig(goal_condition=True).validate()
    assert len(TILING_KEYPOINTS) == 2
