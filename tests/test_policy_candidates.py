"""Best-of-N planning with a state policy: the goal distance that ranks candidate plans
(policy.pushl.goal_distance), the block frame's way back to the world, and
``DiffusionConfig.num_candidates``."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from policy.diffusion.config import DiffusionConfig, InverseDynamicsConfig, PolicyConfig, UNetConfig, with_sampling
from policy.diffusion.model import DiffusionPolicyModel
from policy.diffusion.normalizer import Normalizer
from policy.pushl.block_frame import pusher_frame, states_from_frame, states_to_frame
from policy.pushl.goal_distance import TILING_KEYPOINTS, goal_distance
from policy.pushl.task import GOAL_POSES, evaluate_poses, observation_from_state
from s2r.core.errors import ConfigError

torch.set_num_threads(1)
coord = st.floats(60.0, 450.0)
angle = st.floats(-math.pi, math.pi)


def _obs(poses, pusher=(100.0, 100.0)) -> np.ndarray:
    return observation_from_state(np.r_[np.ravel(poses), pusher])


def test_goal_distance_is_zero_on_both_tilings_and_the_mean_keypoint_offset_elsewhere():
    goal = np.array(GOAL_POSES)
    swapped = goal[::-1]  # each block on the other's goal pose: the goal turned by a half turn
    assert evaluate_poses(swapped)["success"]  # the task accepts the second tiling
    assert goal_distance(_obs(goal)[:28]) == pytest.approx(0.0, abs=1e-9)
    assert goal_distance(_obs(swapped)[:28]) == pytest.approx(0.0, abs=1e-9)
    shifted = goal + [[3.0, 4.0, 0.0], [3.0, 4.0, 0.0]]  # both blocks 5 units off
    assert goal_distance(_obs(shifted)[:28]) == pytest.approx(5.0, abs=1e-9)
    # batched, from a tensor, with the leading shape kept
    kp = torch.as_tensor(np.stack([_obs(goal)[:28], _obs(shifted)[:28]]))[None]
    assert np.allclose(goal_distance(kp), [[0.0, 5.0]], atol=1e-9)
    assert TILING_KEYPOINTS.shape == (2, 14, 2)
    with pytest.raises(ValueError, match="28"):
        goal_distance(np.zeros(30))


@settings(max_examples=30, deadline=None)
@given(coord, coord, angle, coord, coord, angle, coord, coord)
def test_states_come_back_from_the_block_frame(u0, v0, a0, u1, v1, a1, pu, pv):
    s = torch.as_tensor(_obs([[u0, v0, a0], [u1, v1, a1]], (pu, pv)))[None]
    j, pose = pusher_frame(s)
    window = torch.stack([s, s + 1.0], 1)  # (1, 2, 30)
    back = states_from_frame(states_to_frame(window, j, pose), j, pose)
    assert torch.allclose(back, window, atol=1e-7)


def _tiny(variant: str = "ours", frame: str = "world", candidates: int = 1) -> DiffusionPolicyModel:
    torch.manual_seed(0)
    cfg = PolicyConfig(variant=variant, frame=frame, unet=UNetConfig(down_dims=(8, 16), step_embed_dim=16, n_groups=4),
                       inverse=InverseDynamicsConfig(hidden_dims=(32,)),
                       diffusion=DiffusionConfig(num_candidates=candidates))
    return DiffusionPolicyModel(cfg).eval()


@pytest.mark.parametrize("frame", ["world", "block"])
def test_the_candidate_nearest_the_goal_is_executed(frame):
    rs = np.random.RandomState(0)
    norms = Normalizer.fit(rs.rand(100, 30) * 512), Normalizer.fit(rs.rand(100, 2) * 512)
    obs = torch.as_tensor(np.stack([_obs([[200, 150, 0.3], [320, 330, -1.0]], (180, 120))] * 2),
                          dtype=torch.float32)[None]
    n = 6
    best_of_n = _tiny(frame=frame, candidates=n)
    single = _tiny(frame=frame)
    single.load_state_dict(best_of_n.state_dict())
    # the n candidates are the n samples one batch of n identical observations draws
    acts_n = best_of_n.plan_actions(obs, *norms, torch.Generator().manual_seed(3), num_steps=2)
    batch = obs.repeat(n, 1, 1)
    if frame == "block":
        from policy.pushl.block_frame import from_frame_points, window_to_frame

        obs_f, _, feats, pose, j = window_to_frame(batch)
        out = single.plan(norms[0].normalize(obs_f), torch.Generator().manual_seed(3), frame=feats, num_steps=2)
        acts = from_frame_points(single.readout_actions(out, *norms).double(), pose.double()).float()
        states = states_from_frame(norms[0].unnormalize(out["states"]).double(), j, pose.double())
    else:
        out = single.plan(norms[0].normalize(batch), torch.Generator().manual_seed(3), num_steps=2)
        acts, states = single.readout_actions(out, *norms), norms[0].unnormalize(out["states"])
    dist = goal_distance(states[:, -1, :28])
    assert len(set(np.round(dist, 6))) == n  # the candidates differ
    assert acts_n.shape == (1, 4, 2)
    assert torch.allclose(acts_n[0], acts[int(np.argmin(dist))].to(acts_n.dtype), atol=1e-5)


def _tiny_cut(frame: str, n: int, kept: int, cut_after: int) -> DiffusionPolicyModel:
    model = _tiny(frame=frame, candidates=n)
    model.cfg.diffusion = with_sampling(model.cfg.diffusion, kept=kept, cut_after=cut_after)
    return model


class _CountingNet(torch.nn.Module):
    """Wraps a U-Net and records the batch size of every call."""

    def __init__(self, net: torch.nn.Module) -> None:
        super().__init__()
        self.net, self.batches = net, []

    def forward(self, x, t, cond=None):
        self.batches.append(x.shape[0])
        return self.net(x, t, cond)


@pytest.mark.parametrize("frame", ["world", "block"])
def test_a_cut_denoises_only_the_kept_candidates_and_runs_the_best_of_them(frame):
    rs = np.random.RandomState(0)
    norms = Normalizer.fit(rs.rand(100, 30) * 512), Normalizer.fit(rs.rand(100, 2) * 512)
    o = [_obs([[200, 150, 0.3], [320, 330, -1.0]], (180, 120)), _obs([[260, 220, 1.1], [150, 380, 0.2]], (300, 90))]
    obs = torch.as_tensor(np.stack([np.stack([x, x]) for x in o]), dtype=torch.float32)  # 2 observations
    n, kept, steps = 6, 2, 4
    full = _tiny_cut(frame, n, 0, 2)
    cut = _tiny_cut(frame, n, kept, 2)
    cut.load_state_dict(full.state_dict())
    net = _CountingNet(cut.unet)
    acts_cut = cut.plan_actions(obs, *norms, torch.Generator().manual_seed(3), num_steps=steps, net=net)
    assert net.batches == [2 * n, 2 * n, 2 * kept, 2 * kept]  # all 12 for 2 steps, then the 2 x 2 kept
    assert acts_cut.shape == (2, 4, 2)
    # the multistep solver narrows its remembered x0 with the cut (else its shapes would clash)
    acts_dpm = cut.plan_actions(obs, *norms, torch.Generator().manual_seed(3), num_steps=steps, sampler="dpmpp2m")
    assert acts_dpm.shape == (2, 4, 2) and torch.isfinite(acts_dpm).all() and not torch.equal(acts_dpm, acts_cut)
    # kept = n, or a cut at the last step, is no cut: the same actions as without one
    acts_full = full.plan_actions(obs, *norms, torch.Generator().manual_seed(3), num_steps=steps)
    for k, after in ((n, 2), (kept, steps), (n + 3, 1)):
        same = _tiny_cut(frame, n, k, after)
        same.load_state_dict(full.state_dict())
        assert torch.equal(same.plan_actions(obs, *norms, torch.Generator().manual_seed(3), num_steps=steps), acts_full)
    # the kept plans: each observation's candidates ranked by their predicted x0 after 2 steps
    record = {}
    orig = cut.diffusion.p_mean_variance

    def spy(*a, **kw):
        mean, logvar, x0 = orig(*a, **kw)
        record.setdefault("x0", []).append(x0.clone())
        return mean, logvar, x0

    cut.diffusion.p_mean_variance = spy
    again = cut.plan_actions(obs, *norms, torch.Generator().manual_seed(3), num_steps=steps)
    assert torch.equal(again, acts_cut)
    x0_at_cut = record["x0"][1]  # (12, T_p, 30), normalised, in the frame
    if frame == "block":
        from policy.pushl.block_frame import window_to_frame

        _, _, _, pose, j = window_to_frame(obs.repeat_interleave(n, 0))
        world = states_from_frame(norms[0].unnormalize(x0_at_cut).double(), j, pose.double())
    else:
        world = norms[0].unnormalize(x0_at_cut)
    d = goal_distance(world[:, -1, :28]).reshape(2, n)
    final = record["x0"][-1]  # the last step's rows: the kept ones
    assert final.shape[0] == 2 * kept
    # the rows that went on are the kept-nearest of each observation: their later x0 continue
    # those samples, so each kept row's x0 after the next step is nearest its own cut row
    nxt = record["x0"][2]
    for b in range(2):
        chosen = set(np.argsort(d[b], kind="stable")[:kept].tolist())
        rows = record["x0"][1][b * n:(b + 1) * n]
        for r in range(kept):
            near = int(torch.cdist(nxt[b * kept + r].flatten()[None], rows.flatten(1)).argmin())
            assert near in chosen


def test_a_cut_needs_a_whole_number_of_kept_candidates():
    for bad in (-1, 257, 1.5, True):
        with pytest.raises(ConfigError, match="candidates_kept"):
            DiffusionConfig(candidates_kept=bad).validate()
    for bad in (0, -2, 2.0):
        with pytest.raises(ConfigError, match="cut_after_steps"):
            DiffusionConfig(cut_after_steps=bad).validate()
    assert DiffusionConfig(num_candidates=8, candidates_kept=4).kept_candidates == 4
    assert DiffusionConfig(num_candidates=2, candidates_kept=4).kept_candidates == 2  # at most all of them
    assert DiffusionConfig(num_candidates=8).kept_candidates == 8


def test_candidates_are_refused_where_no_states_are_predicted_or_out_of_range():
    with pytest.raises(ConfigError, match="variant dp predicts actions only"):
        _tiny("dp", candidates=4)
    for bad in (0, 257, 2.5, True):
        with pytest.raises(ConfigError, match="num_candidates"):
            DiffusionConfig(num_candidates=bad).validate()
    assert with_sampling(DiffusionConfig(), candidates=8).num_candidates == 8
    with pytest.raises(ConfigError, match="Push-L layout"):
        PolicyConfig(state_dim=20, pusher_index=18, diffusion=DiffusionConfig(num_candidates=2)).validate()


def test_the_committed_block_frame_checkpoint_plans_with_candidates():
    from pathlib import Path

    from policy.diffusion.runtime import load_policy_from_checkpoint

    path = Path(__file__).resolve().parent.parent / "fixtures/policy/ours_block.pt"
    pol = load_policy_from_checkpoint(path, diffusion={"candidates": 4, "temperature": 1.0})
    assert pol.cfg.frame == "block" and pol.cfg.variant == "ours" and pol.cfg.diffusion.num_candidates == 4
    o = _obs([[200, 150, 0.3], [320, 330, -1.0]], (180, 120))
    acts = pol.plan(np.stack([o, o]))
    assert acts.shape == (4, 2) and np.isfinite(acts).all()
    # the targets stay near the pusher (sim units), as a push does: none across the table
    assert np.linalg.norm(acts - o[28:30], axis=1).max() < 100.0


def _shipped_sampling_checkpoint(name: str, temperature: float = 1.0, sampler: str = "ddim", steps: int = 8) -> dict:
    """fixtures/policy/NAME: a goal-conditioned block-frame ``ours`` that samples as shipped
    (best of 8 plans of ``sampler`` x ``steps`` at ``temperature``) with no flags -> its
    loaded checkpoint dict."""
    from pathlib import Path

    from policy.diffusion.checkpoint import load_checkpoint
    from policy.diffusion.runtime import load_policy_from_checkpoint

    path = Path(__file__).resolve().parent.parent / "fixtures/policy" / name
    pol = load_policy_from_checkpoint(path)
    assert pol.cfg.frame == "block" and pol.cfg.goal_condition and pol.cfg.cond_dim == 2 * 30 + 5 + 28
    d = pol.cfg.diffusion
    assert (d.num_candidates, d.init_noise_temperature, d.sampler, d.num_inference_steps) == (8, temperature, sampler,
                                                                                              steps)
    return load_checkpoint(path)


def _assert_chosen_by_rollouts(ck: dict, screen_seeds: tuple[int, int], screen: list[int],
                               confirm_seeds: tuple[int, int], confirm: tuple[int, int], incumbent: str) -> None:
    """``ck``'s selection record: sampled as shipped, chosen on validation seeds only (never
    100000-100049), the screen's best (its successes ``screen``, sorted) is the exported
    snapshot, then it beat ``incumbent`` on fresh seeds (``confirm`` = challenger, incumbent)."""
    from policy.diffusion.selection import best_row

    (a, b), (c, d) = screen_seeds, confirm_seeds
    sel = ck["selection"]
    assert sel["seeds"] == list(range(a, d + 1)) and sel["sampling"] == {"candidates": 8, "temperature": 1.0}
    assert not set(sel["seeds"]) & set(range(100000, 100050))  # never the test seeds
    assert all(r["successes"] == sum(h["successes"] for h in r["halves"]) for r in sel["rows"])
    rows = [r for r in sel["rows"] if r["stage"] == "screen"]
    assert all(r["episodes"] == 100 and r["seeds"] == f"{a}-{b}" for r in rows)
    assert sorted(r["successes"] for r in rows) == screen
    assert best_row(rows)["path"] == ck["exported_from"]
    roles = {r["role"]: r for r in sel["rows"] if r["stage"] == "confirm"}
    assert roles["challenger"]["path"] == ck["exported_from"]
    assert roles["challenger"]["seeds"] == roles["incumbent"]["seeds"] == f"{c}-{d}"
    assert (roles["challenger"]["successes"], roles["incumbent"]["successes"]) == confirm
    assert roles["incumbent"]["path"] == incumbent


@pytest.mark.parametrize("name, sampling, train_seed, screen_seeds, screen, confirm_seeds, confirm, incumbent", [
    # session 32, the shipped ours.pt: training seed 3, screened 79 against session 31's
    # ours.pt (now ours_w128_s2.pt) 74 on 6750-6849, then 76 against 74 on 6850-6949, both at
    # temperature 1 with DDIM x8; exported at 0.75 since session 33, with DPM-Solver++(2M) x6
    # since session 34 (tests below)
    ("ours.pt", (0.75, "dpmpp2m", 6), 3, (6750, 6849), [74, 79], (6850, 6949), (76, 74),
     "fixtures/policy/ours_w128_s2.pt"),
    # session 31 (shipped as ours.pt then): training seed 2, 80 against session 30's ours.pt
    # (now ours_r4.pt) 66 on 6300-6399, then 78 against 66 on 6400-6499
    ("ours_w128_s2.pt", (1.0, "ddim", 8), 2, (6300, 6399), [66, 80], (6400, 6499), (78, 66),
     "fixtures/policy/ours_r4.pt"),
])
def test_the_wide_checkpoints_sample_as_they_were_chosen(name, sampling, train_seed, screen_seeds, screen,
                                                         confirm_seeds, confirm, incumbent):
    """The two wide checkpoints (sessions 31-32) are the shipped configuration with a twice wider
    U-Net (channels 128, 256), run to the end of its 30000-step schedule on the 200 expert
    demonstrations plus the policy's own successes of at most 340 steps from five rounds of
    self-imitation (690 of its own, 890 in all), exported with the shipped sampling and the rows
    each was chosen on: a screen against the then shipped ours.pt on validation seeds, then the
    same pair on fresh seeds. Never the test seeds."""
    temperature, sampler, steps = sampling
    ck = _shipped_sampling_checkpoint(name, temperature, sampler, steps)
    assert ck["exported_sampling"] == {"candidates": 8, "temperature": temperature,
                                       **({} if sampler == "ddim" else {"sampler": sampler, "num_steps": steps})}
    assert (ck["step"], ck["train_config"]["seed"], ck["train_config"]["steps"]) == (30000, train_seed, 30000)
    assert (ck["dataset"]["episodes"], ck["dataset"]["samples"]) == (890, 239578)
    assert ck["exported_from"] == f"runs/r5_w128_s{train_seed}/ema_0030000.pt"
    assert tuple(ck["policy_config"]["unet"]["down_dims"]) == (128, 256)
    _assert_chosen_by_rollouts(ck, screen_seeds, screen, confirm_seeds, confirm, incumbent)


def test_the_shipped_checkpoint_samples_at_the_temperature_chosen_by_rollouts():
    """Session 33: the shipped ours.pt (the same weights as session 32's) samples its 8 plans at
    initial-noise temperature 0.75, chosen on validation seeds only: 151 against 1.0's 143 on
    6950-7149, again 155 against 141 on fresh seeds 7150-7349; then 0.5 tied 0.75 (162 and
    162 on 7350-7549), and a tie keeps the incumbent. Never the test seeds."""
    ck = _shipped_sampling_checkpoint("ours.pt", 0.75, "dpmpp2m", 6)
    assert ck["exported_from"] == "runs/r5_w128_s3/ema_0030000.pt"
    sel = ck["sampling_selection"]
    assert sel["sampling"] == {"candidates": 8, "temperature": 0.75} and sel["max_steps"] == 500
    assert sel["seeds"] == list(range(6950, 7550)) and not set(sel["seeds"]) & set(range(100000, 100050))
    got = {(r["stage"], r["sampling"]["temperature"]): (r["seeds"], r["episodes"], r["successes"]) for r in sel["rows"]}
    assert got == {("screen", 0.75): ("6950-7149", 200, 151), ("screen", 1.0): ("6950-7149", 200, 143),
                   ("confirm", 0.75): ("7150-7349", 200, 155), ("confirm", 1.0): ("7150-7349", 200, 141),
                   ("screen 2", 0.5): ("7350-7549", 200, 162), ("screen 2", 0.75): ("7350-7549", 200, 162)}
    assert all(r["successes"] == sum(h["successes"] for h in r["halves"]) for r in sel["rows"])
    for stage in ("screen", "confirm", "screen 2"):  # the exported temperature won or tied every stage it was in
        rows = {r["sampling"]["temperature"]: r["successes"] for r in sel["rows"] if r["stage"] == stage}
        assert rows[0.75] == max(rows.values())


def test_the_shipped_checkpoint_solves_its_plans_with_the_sampler_chosen_by_rollouts():
    """Session 34: the shipped ours.pt (the same weights and temperature) solves the
    probability-flow ODE of its 8 plans with DPM-Solver++(2M) in 6 U-Net passes instead of
    DDIM's 8 (39.4 against 52.3 ms a planning call on one thread, `benchmarks/candidates_latency.py
    --candidates 1,8 --samplers ddim,dpmpp2m --inference-steps 8,6,5`), chosen on validation
    seeds only: 79 against DDIM x8's 75 on 7750-7849 (DDIM x6 76, DPM-Solver++ x5 78), then
    130 against 117 of 150 on fresh seeds 7850-7999. Never the test seeds."""
    ck = _shipped_sampling_checkpoint("ours.pt", 0.75, "dpmpp2m", 6)
    sel = ck["sampler_selection"]
    assert sel["sampling"] == {"sampler": "dpmpp2m", "inference_steps": 6, "candidates": 8, "temperature": 0.75}
    assert sel["seeds"] == list(range(7750, 8000)) and not set(sel["seeds"]) & set(range(100000, 100050))
    got = {(r["stage"], r["role"], r["sampling"]["sampler"], r["sampling"]["inference_steps"]):
           (r["seeds"], r["episodes"], r["successes"]) for r in sel["rows"]}
    assert got == {("screen", "challenger", "dpmpp2m", 6): ("7750-7849", 100, 79),
                   ("screen", "incumbent", "ddim", 8): ("7750-7849", 100, 75),
                   ("screen", "screened", "ddim", 6): ("7750-7849", 100, 76),
                   ("screen", "screened", "dpmpp2m", 5): ("7750-7849", 100, 78),
                   ("confirm", "challenger", "dpmpp2m", 6): ("7850-7999", 150, 130),
                   ("confirm", "incumbent", "ddim", 8): ("7850-7999", 150, 117)}
    assert all(r["successes"] == sum(h["successes"] for h in r["halves"]) for r in sel["rows"])
    for stage in ("screen", "confirm"):  # the exported sampler won both stages it was in
        rows = {(r["sampling"]["sampler"], r["sampling"]["inference_steps"]): r["successes"]
                for r in sel["rows"] if r["stage"] == stage}
        assert rows["dpmpp2m", 6] == max(rows.values())
    # the earlier choices stay on record: the training seed and the temperature
    assert ck["selection"]["sampling"] == {"candidates": 8, "temperature": 1.0}
    assert ck["sampling_selection"]["sampling"] == {"candidates": 8, "temperature": 0.75}


def test_the_session_30_checkpoint_samples_as_it_was_chosen():
    """fixtures/policy/ours_r4.pt (shipped as ours.pt in session 30) is the same configuration and training seed (2),
    run to the end of its 30000-step schedule, on the 200 expert demonstrations plus the
    policy's own successes of at most 340 steps from four rounds of self-imitation (458
    demonstrations), exported with the shipped sampling and the rows it was chosen on: a
    screen on validation seeds 5800-5899 (30000 steps 70, a 45000-step schedule 64, the
    previous ours.pt, now ours_r2.pt, 53), then the screen's best against ours_r2.pt on
    fresh seeds 5900-5999 (68 against 49). Never the test seeds."""
    ck = _shipped_sampling_checkpoint("ours_r4.pt")
    assert ck["exported_sampling"] == {"candidates": 8, "temperature": 1.0}
    assert (ck["step"], ck["train_config"]["seed"], ck["train_config"]["steps"]) == (30000, 2, 30000)
    assert (ck["dataset"]["episodes"], ck["dataset"]["samples"]) == (658, 178007)
    assert ck["exported_from"] == "runs/r4_cap340_s2_30000/ema_0030000.pt"
    _assert_chosen_by_rollouts(ck, (5800, 5899), [53, 64, 70], (5900, 5999), (68, 49), "fixtures/policy/ours_r2.pt")


def test_the_session_29_checkpoint_samples_as_it_was_chosen():
    """fixtures/policy/ours_r2.pt (shipped as ours.pt in session 29) is the same configuration
    and training seed (2, step 20000) trained on the 200 expert demonstrations plus the
    policy's own successes of at most 340 steps (rounds 1 and 2 of self-imitation: 103
    demonstrations), exported with the
    shipped sampling in its config and the rows it was chosen on: a screen on validation seeds
    5500-5599 (the faster successes 64, all successes 44, session 28's round-1 policy 46, the
    previous ours.pt 46), then the screen's best against the previous ours.pt on fresh seeds
    5600-5699 (54 against 29). Never the test seeds."""
    ck = _shipped_sampling_checkpoint("ours_r2.pt")
    assert ck["exported_sampling"] == {"candidates": 8, "temperature": 1.0}
    assert (ck["step"], ck["train_config"]["seed"]) == (20000, 2)
    assert (ck["dataset"]["episodes"], ck["dataset"]["samples"]) == (303, 83269)
    assert ck["exported_from"] == "runs/r2_fast340_s2/ema_0020000.pt"
    _assert_chosen_by_rollouts(ck, (5500, 5599), [44, 46, 46, 64], (5600, 5699), (54, 29), "fixtures/policy/ours_paper.pt")


def test_the_paper_protocol_checkpoint_samples_as_it_was_chosen():
    """fixtures/policy/ours_paper.pt (shipped as ours.pt in sessions 26-28; the paper protocol's
    row: the 200 expert demonstrations only) is the goal-conditioned block-frame ``ours``
    trained with ``--seed 2`` (``runs/ps200_block_goal_30k_s2``, step 20000), exported with
    the sampling it was judged with (8 candidates at temperature 1) written into its config
    and the rows it was chosen on: a screen of six snapshots (training seeds 0-2, steps 20000
    and 30000) on validation seeds 5000-5099, then the screen's best against the checkpoint
    shipped before it (``ours_seed0.pt``, session 20) on fresh validation seeds 5100-5199.
    ours_seed0.pt, ours_block.pt (shipped in session 19) and the legacy checkpoint keep theirs."""
    from pathlib import Path

    from policy.diffusion.checkpoint import load_checkpoint
    from policy.diffusion.runtime import load_policy_from_checkpoint
    from policy.diffusion.selection import best_row

    root = Path(__file__).resolve().parent.parent / "fixtures/policy"
    ck = _shipped_sampling_checkpoint("ours_paper.pt")
    sel = ck["selection"]
    assert sel["sampling"] == {"candidates": 8, "temperature": 1.0}
    assert sel["seeds"] == list(range(5000, 5200))
    assert not set(sel["seeds"]) & set(range(100000, 100050))  # never the test seeds
    assert (sel["step"], ck["step"], ck["train_config"]["seed"]) == (20000, 20000, 2)

    screen = [r for r in sel["rows"] if r["stage"] == "screen"]
    confirm = {r["role"]: r for r in sel["rows"] if r["stage"] == "confirm"}
    assert len(screen) == 6 and {(r["train_seed"], r["step"]) for r in screen} == {(k, s) for k in (0, 1, 2) for s in (20000, 30000)}
    assert all(r["episodes"] == 100 and r["seeds"] == "5000-5099" for r in screen)
    # each row is its two halves of 50 seeds
    assert all(r["successes"] == sum(h["successes"] for h in r["halves"]) for r in sel["rows"])
    # the screen's best by validation successes, then mean score, is the exported snapshot ...
    best = best_row(screen)
    assert (best["train_seed"], best["step"], best["successes"]) == (2, 20000, 51)
    assert ck["exported_from"] == best["path"] == confirm["challenger"]["path"]
    # ... and it beats the previously shipped snapshot on seeds the screen did not see
    assert confirm["challenger"]["seeds"] == confirm["incumbent"]["seeds"] == "5100-5199"
    assert (confirm["challenger"]["successes"], confirm["incumbent"]["successes"]) == (47, 39)
    assert (confirm["incumbent"]["train_seed"], confirm["incumbent"]["step"]) == (0, 30000)
    seed0 = load_checkpoint(root / "ours_seed0.pt")
    assert (seed0["step"], seed0["selection"]["step"], seed0["train_config"]["seed"]) == (30000, 30000, 0)
    block = load_policy_from_checkpoint(root / "ours_block.pt", diffusion={"candidates": 8}).cfg
    assert block.frame == "block" and not block.goal_condition
    legacy = load_policy_from_checkpoint(root / "ours_legacy.pt").cfg.diffusion
    assert (legacy.num_candidates, legacy.init_noise_temperature) == (1, 0.5)


def test_the_shipped_dp_sees_what_the_shipped_ours_sees():
    """fixtures/policy/dp.pt (session 21), the paper protocol's dp row, is trained on the same data
    with the same inputs as ours_paper.pt: block frame and goal error in the condition, one plan
    (dp predicts no states to rank); dp_block.pt (session 20) is the same without the goal."""
    from pathlib import Path

    from policy.diffusion.checkpoint import load_checkpoint
    from policy.diffusion.runtime import load_policy_from_checkpoint

    root = Path(__file__).resolve().parent.parent / "fixtures/policy"
    ours, dp = (load_policy_from_checkpoint(root / n).cfg for n in ("ours_paper.pt", "dp.pt"))
    assert (dp.variant, dp.frame, dp.goal_condition, dp.diffusion.num_candidates) == ("dp", "block", True, 1)
    assert dp.cond_dim == ours.cond_dim == 2 * 30 + 5 + 28
    data = {n: load_checkpoint(root / n)["dataset"] for n in ("ours_paper.pt", "dp.pt")}
    assert data["dp.pt"]["episodes"] == data["ours_paper.pt"]["episodes"] == 200
    assert data["dp.pt"]["samples"] == data["ours_paper.pt"]["samples"]
    block = load_policy_from_checkpoint(root / "dp_block.pt").cfg
    assert (block.variant, block.frame, block.goal_condition) == ("dp", "block", False)


def test_the_shipped_protocol_dp_has_the_shipped_ours_data_and_steps():
    """fixtures/policy/dp_shipped.pt (session 31), the shipped protocol's dp row, is trained on
    the same 890 demonstrations (the same file by fingerprint), inputs, windows and steps as
    the shipped ours.pt, with one plan per call."""
    from pathlib import Path

    from policy.diffusion.checkpoint import load_checkpoint
    from policy.diffusion.runtime import load_policy_from_checkpoint

    root = Path(__file__).resolve().parent.parent / "fixtures/policy"
    ours, dp = (load_checkpoint(root / n) for n in ("ours.pt", "dp_shipped.pt"))
    assert dp["dataset"]["fingerprint"] == ours["dataset"]["fingerprint"]
    assert (dp["dataset"]["episodes"], dp["dataset"]["samples"]) == (890, 239578)
    assert dp["step"] == ours["step"] == dp["train_config"]["steps"] == 30000
    for key in ("batch_size", "augment", "windows"):
        assert dp["train_config"][key] == ours["train_config"][key]
    cfg = load_policy_from_checkpoint(root / "dp_shipped.pt").cfg
    assert (cfg.variant, cfg.frame, cfg.goal_condition, cfg.diffusion.num_candidates) == ("dp", "block", True, 1)
