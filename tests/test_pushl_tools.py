"""Push-L evaluator, policy registry, demonstration files and the ``s2r pushl`` commands."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from policy.pushl.demos import write_demos
from policy.pushl.env import PushLEnv
from policy.pushl.evaluate import (
    Policy,
    evaluate_policy,
    left_arena,
    load_init_states,
    load_policy,
    parse_seed_range,
    run_episode,
)
from s2r.cli import main
from s2r.core.errors import S2RError
from transforms.blocks import BLOCKS

GOAL_STATE = [*BLOCKS["L0"].goal, *BLOCKS["L1"].goal, 100.0, 100.0]


class Hold:
    """Keeps the pusher where it is (a chunk of 3 targets per call)."""

    def reset(self) -> None:
        self.calls = 0

    def act(self, obs, env):
        self.calls += 1
        return np.repeat(obs[28:30][None], 3, axis=0)


def test_protocol_and_chunks() -> None:
    pol = Hold()
    assert isinstance(pol, Policy)
    r = run_episode(pol, seed=100001, max_steps=10)
    assert r.steps == 10 and pol.calls == 4  # 3 + 3 + 3 + 1
    assert r.states.shape == (11, 8) and r.actions.shape == (10, 2)
    assert r.success is False


def test_stops_early_on_success() -> None:
    r = run_episode(Hold(), init_state=GOAL_STATE, max_steps=50)
    assert r.success is True and r.steps == 0 and r.max_reward == pytest.approx(1.0)


def test_evaluate_keys() -> None:
    res = evaluate_policy(Hold(), init_states=[GOAL_STATE, [100, 100, 0, 400, 400, 0, 250, 250]], max_steps=3)
    assert res["success_rate"] == 0.5
    assert res["mean_score"] == pytest.approx(0.5)
    assert res["mean_steps"] == pytest.approx(1.5)
    assert len(res["per_episode"]) == 2
    assert res["episodes_block_left_arena"] == 0


def test_an_episode_that_ends_with_the_blocks_static_is_flagged_stalled() -> None:
    from policy.pushl.evaluate import STALL_STEPS

    # holding the pusher away from the blocks: nothing moves for 150 steps -> stalled
    s0 = [150.0, 150.0, 0.0, 360.0, 360.0, 0.0, 60.0, 450.0]
    res = evaluate_policy(Hold(), init_states=[s0], max_steps=STALL_STEPS + 50)
    assert res["per_episode"][0]["stalled"] and res["episodes_stalled"] == 1

    class Sweep:  # pushes L0 along u for the whole episode: the blocks move, not stalled
        def reset(self) -> None:
            pass

        def act(self, obs, env):
            return np.array([obs[28] + 20.0, 165.0])

    r = run_episode(Sweep(), PushLEnv(), init_state=[150.0, 150.0, 0.0, 360.0, 380.0, 0.0, 80.0, 165.0],
                    max_steps=STALL_STEPS + 20)
    assert np.ptp(r.states[-STALL_STEPS:, 0]) > 5.0 and not r.stalled
    # too short to tell, and a success is never a stall
    assert not run_episode(Hold(), init_state=s0, max_steps=STALL_STEPS - 1).stalled
    assert not run_episode(Hold(), init_state=GOAL_STATE, max_steps=STALL_STEPS + 50).stalled


def test_block_squeezed_through_a_wall_is_flagged() -> None:
    class Down:
        def reset(self) -> None:
            pass

        def act(self, obs, env):  # drive the pusher through the bottom wall (v = 5)
            return np.array([obs[28], -200.0])

    s0 = [200.0, 60.0, 0.0, 380.0, 380.0, 0.0, 230.0, 130.0]
    res = evaluate_policy(Down(), init_states=[s0], max_steps=40)
    ep = res["per_episode"][0]
    assert ep["block_left_arena"] and res["episodes_block_left_arena"] == 1
    # it happened in the simulation, not only in the flag: L0's cog ends below the wall
    r = run_episode(Down(), PushLEnv(), init_state=s0, max_steps=40)
    assert r.observations[-1, 13] < 5.0 and r.observations[-1, 27] > 5.0
    assert not left_arena(r.observations[0]) and left_arena(r.observations[-1])


def test_load_policy_errors(tmp_path) -> None:
    assert hasattr(load_policy("expert"), "act")
    with pytest.raises(S2RError, match="does not exist"):
        load_policy(str(tmp_path / "missing.pt"))
    with pytest.raises(S2RError, match="unknown policy"):
        load_policy("banana")


def test_parsers(tmp_path) -> None:
    assert parse_seed_range("5-7") == [5, 6, 7]
    assert parse_seed_range("1,4") == [1, 4]
    with pytest.raises(S2RError):
        parse_seed_range("9-3")
    p = tmp_path / "s.json"
    p.write_text(json.dumps([GOAL_STATE]))
    assert np.allclose(load_init_states(p)[0], GOAL_STATE)
    p.write_text(json.dumps([[1, 2, 3]]))
    with pytest.raises(S2RError, match="entry 0"):
        load_init_states(p)


def test_demo_file_layout_and_replay(tmp_path) -> None:
    env = PushLEnv()
    init = np.array([200.0, 200.0, 0.0, 400.0, 400.0, 0.0, 120.0, 215.0])
    obs, info = env.reset(state=init)
    acts = [(120.0 + 5 * k, 215.0) for k in range(1, 9)]
    states, observations = [info["state"]], [obs]
    for a in acts:
        obs, *_, info = env.step(a)
        states.append(info["state"])
        observations.append(obs)
    T = len(acts)
    S, O = np.array(states[:T]), np.array(observations[:T])
    demo = {
        "seed": -1, "init_state": init, "max_reward": 0.0, "actions": np.array(acts),
        "keypoints": O[:, :28], "agent_pos": O[:, 28:], "block_poses": S[:, :6], "state": S,
    }
    out = tmp_path / "d.hdf5"
    write_demos(out, [demo, demo])
    with h5py.File(out, "r") as f:
        assert f["data"].attrs["total"] == 2 * T
        assert json.loads(f["data"].attrs["env_args"])["env_name"] == "PushL"
        g = f["data/demo_1"]
        assert g.attrs["num_samples"] == T
        shapes = {k: g["obs"][k].shape for k in g["obs"]}
        assert shapes == {"keypoints": (T, 28), "agent_pos": (T, 2), "block_poses": (T, 6), "state": (T, 8)}
        assert g["actions"].dtype == np.float32 and g["actions"].shape == (T, 2)
        stored = g["obs/state"][()]
        init_attr = g.attrs["init_state"]
    # replaying the stored actions from the stored init state reproduces the stored states
    env.reset(state=init_attr)
    replay = [env.get_state()]
    for a in acts[:-1]:
        replay.append(env.step(a)[4]["state"])
    assert np.allclose(np.array(replay), stored, atol=1e-3)


def test_cli_replay_json(tmp_path, capsys) -> None:
    p = tmp_path / "a.json"
    p.write_text(json.dumps([[250.0, 250.0], [250.0, 260.0]]))
    rc = main(["pushl", "replay", "--init-state", "100,100,0,400,400,0,250,250", "--actions", str(p), "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["states"]) == 2 and len(out["states"][0]) == 8
    assert out["states"][0][:6] == [100.0, 100.0, 0.0, 400.0, 400.0, 0.0]


def test_cli_replay_bad_state(tmp_path, capsys) -> None:
    p = tmp_path / "a.json"
    p.write_text("[]")
    assert main(["pushl", "replay", "--init-state", "1,2,3", "--actions", str(p)]) == 2
    assert "8 comma-separated" in capsys.readouterr().err


def test_merge_demo_files(tmp_path) -> None:
    from policy.pushl.demos import merge_demo_files, read_demos

    T = 3
    def demo(seed):
        S = np.tile(np.array(GOAL_STATE), (T, 1))
        return {"seed": seed, "init_state": np.array(GOAL_STATE), "max_reward": 1.0,
                "actions": np.zeros((T, 2)), "keypoints": np.zeros((T, 28)), "agent_pos": np.zeros((T, 2)),
                "block_poses": S[:, :6], "state": S}
    write_demos(tmp_path / "a.hdf5", [demo(5), demo(7)])
    write_demos(tmp_path / "b.hdf5", [demo(7), demo(3)])
    n = merge_demo_files([tmp_path / "a.hdf5", tmp_path / "b.hdf5"], tmp_path / "m.hdf5", limit=10)
    assert n == 3
    demos, args = read_demos(tmp_path / "m.hdf5")
    assert [d["seed"] for d in demos] == [3, 5, 7]
    assert len(args["merged_from"]) == 2


def test_merge_demo_files_caps_the_length_per_source(tmp_path) -> None:
    """``max_steps=[None, 4]``: every demonstration of the first file, only those of at most 4
    steps of the second (kept counts recorded); a cap list of the wrong length or a cap < 1 is refused."""
    from policy.pushl.demos import merge_demo_files, read_demos

    from s2r.core.errors import S2RError

    def demo(seed, T):
        S = np.tile(np.array(GOAL_STATE), (T, 1))
        return {"seed": seed, "init_state": np.array(GOAL_STATE), "max_reward": 1.0,
                "actions": np.zeros((T, 2)), "keypoints": np.zeros((T, 28)), "agent_pos": np.zeros((T, 2)),
                "block_poses": S[:, :6], "state": S}
    write_demos(tmp_path / "a.hdf5", [demo(1, 9), demo(2, 3)])
    write_demos(tmp_path / "b.hdf5", [demo(3, 4), demo(4, 5), demo(5, 2)])
    n = merge_demo_files([tmp_path / "a.hdf5", tmp_path / "b.hdf5"], tmp_path / "m.hdf5", max_steps=[None, 4])
    assert n == 4
    demos, args = read_demos(tmp_path / "m.hdf5")
    assert [(d["seed"], len(d["actions"])) for d in demos] == [(1, 9), (2, 3), (3, 4), (5, 2)]
    assert args["merged_from"][1]["max_steps"] == 4 and args["merged_from"][1]["kept"] == 2
    assert "max_steps" not in args["merged_from"][0]
    with pytest.raises(S2RError, match="1 max_steps entries for 2 input files"):
        merge_demo_files([tmp_path / "a.hdf5", tmp_path / "b.hdf5"], tmp_path / "x.hdf5", max_steps=[4])
    with pytest.raises(S2RError, match="max_steps entry 0 must be a positive integer"):
        merge_demo_files([tmp_path / "a.hdf5", tmp_path / "b.hdf5"], tmp_path / "x.hdf5", max_steps=[None, 0])
    assert not (tmp_path / "x.hdf5").exists()
