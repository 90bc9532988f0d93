"""The perturbed-expert rollout actor (DART-style disturbances) of ``s2r policy collect``:
the disturbances (hold / offset), which steps get labels, determinism per seed, the file,
bad settings."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from policy.diffusion.collected import load_collected
from policy.pushl.dagger import collect
from policy.pushl.env import PushLEnv
from policy.pushl.evaluate import run_episode
from policy.pushl.expert import AGENT_MAX, AGENT_MIN
from policy.pushl.perturbed_expert import PerturbConfig, PerturbedExpert
from policy.pushl.policy import load_expert
from s2r.cli import main
from s2r.core.errors import ConfigError, S2RError

from test_policy_train import TINY, tiny_checkpoint  # noqa: E402  (tests folder is on sys.path under pytest)

torch.set_num_threads(1)
SHORT = {**TINY, "T_p": 8}


def _actor(**kw) -> PerturbedExpert:
    return PerturbedExpert(load_expert("expert", 4), PerturbConfig(**kw))


def test_hold_keeps_the_target_where_the_pusher_was_and_then_the_expert_plans_again():
    actor = _actor(gap=(5, 5), length=(3, 3), hold_fraction=1.0, label_after=2)
    actor.seed_episode(6000)
    env = PushLEnv()
    obs, _ = env.reset(seed=6000)
    actor.reset()
    acts, agents = [], []
    for t in range(14):
        agents.append(env.agent_pos.copy())
        if t == 8:
            fresh = load_expert("expert", 4).act(obs, env)  # plans from the state; env not stepped
        a = actor.act(obs, env)
        acts.append(a)
        obs, *_ = env.step(a)
    assert actor.disturbed[0] == (5, 8, "hold")
    for t in (5, 6, 7):  # the target of the pusher's position at step 5, three steps long
        assert np.array_equal(acts[t], agents[5])
    # from step 8 the expert plans from the state: its first target, as a fresh expert's from there
    assert np.array_equal(acts[8], fresh) and not np.array_equal(acts[8], agents[5])
    assert actor.disturbed[1][0] == 8 + 5
    assert [t for t in range(14) if actor.label_at(t)] == [5, 6, 7, 8, 9, 13]  # the second began at 13


def test_offset_targets_lie_at_the_drawn_distance_inside_the_arena():
    actor = _actor(gap=(2, 2), length=(1, 1), hold_fraction=0.0, offset=(20.0, 20.0))
    actor.seed_episode(6001)
    env = PushLEnv()
    obs, _ = env.reset(seed=6001)
    actor.reset()
    n = 0
    for t in range(30):
        agent = env.agent_pos.copy()
        a = actor.act(obs, env)
        if actor.disturbed and actor.disturbed[-1][0] == t:
            n += 1
            assert actor.disturbed[-1][2] == "offset"
            assert np.all(a >= AGENT_MIN - 1e-9) and np.all(a <= AGENT_MAX + 1e-9)
            inside = np.all(agent + 20.0 * (a - agent) / max(np.linalg.norm(a - agent), 1e-9) >= AGENT_MIN) and \
                np.all(agent + 20.0 * (a - agent) / max(np.linalg.norm(a - agent), 1e-9) <= AGENT_MAX)
            if inside:  # not clipped at a wall: exactly 20 units away
                assert np.linalg.norm(a - agent) == pytest.approx(20.0, abs=1e-6)
        obs, *_ = env.step(a)
    assert n == 10  # every third step: 2 expert steps, 1 disturbed


def test_disturbances_depend_on_the_seed_only():
    def run(seed: int) -> np.ndarray:
        actor = _actor()
        actor.seed_episode(seed)
        return run_episode(actor, PushLEnv(), seed=seed, max_steps=60).actions

    a, b, c = run(6002), run(6002), run(6003)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


@pytest.mark.parametrize("kw, field", [
    ({"gap": (0, 5)}, "gap"), ({"gap": (6, 5)}, "gap"), ({"length": (2.5, 3)}, "length"),
    ({"offset": (5.0, float("nan"))}, "offset"), ({"offset": (-1.0, 5.0)}, "offset"),
    ({"hold_fraction": 1.5}, "hold fraction"), ({"label_after": -1}, "label_after"),
])
def test_bad_settings_name_the_field(kw, field):
    with pytest.raises(ConfigError, match=field):
        PerturbConfig(**kw).validate()


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory) -> Path:
    return tiny_checkpoint(tmp_path_factory.mktemp("perturbed"), SHORT)


def test_collect_labels_only_disturbed_steps_and_records_the_settings(ckpt, tmp_path):
    cfg = PerturbConfig(gap=(6, 6), length=(2, 2), hold_fraction=1.0, label_after=2)
    res = collect(ckpt, [6004], tmp_path / "p.hdf5", max_steps=24, actor="perturbed-expert", perturb=cfg,
                  progress=False)
    c = load_collected(tmp_path / "p.hdf5")
    # disturbances at steps 6-7, 14-15, 22-23 (6 expert steps between); labelled are the multiples of
    # T_a = 4 within [start, end + 2): 8 (in 6..9) and 16 (in 14..17); 24 (in 22..25) is past the episode
    assert c.step.tolist() == [8, 16] and res["disturbances"] == 3 and res["actor"] == "perturbed-expert"
    assert c.attrs["perturb_config"]["gap"] == [6, 6] and c.attrs["actor"] == "perturbed-expert"
    # the rollout's targets at the held steps are the pusher's position when each hold began
    acts = c.rollouts["actions"]
    assert np.array_equal(acts[6], acts[7]) and np.array_equal(acts[14], acts[15])


@pytest.mark.parametrize("flags, message", [
    (["--perturb-gap", "5"], "--perturb-gap 5: expected two numbers LO,HI"),
    (["--perturb-gap", "9,3"], "perturbation gap = 9,3: expected integers 1 <= lo <= hi"),
    (["--perturb-offset", "30,10"], "perturbation offset = 30.0,10.0"),
])
def test_collect_cli_refuses_bad_perturbations_before_any_rollout(ckpt, tmp_path, capsys, flags, message):
    out = tmp_path / "x.hdf5"
    rc = main(["policy", "collect", "--checkpoint", str(ckpt), "--seeds", "6004", "--out", str(out),
               "--actor", "perturbed-expert", *flags])
    assert rc != 0 and message in capsys.readouterr().err and not out.exists()


def test_collect_refuses_an_unknown_actor(ckpt, tmp_path):
    with pytest.raises(S2RError, match="actor 'noisy'"):
        collect(ckpt, [6004], tmp_path / "x.hdf5", actor="noisy", progress=False)
