"""`s2r pushl demos` takes the first N successful seeds in seed order, whatever order the
workers finish their episodes in (results arrive unordered so a slow episode does not
freeze the progress report)."""

from __future__ import annotations

import time

import h5py
import numpy as np
import pytest

from policy.pushl import demos as demos_mod
from policy.pushl.demos import _SeedPrefix, generate_demos


def _fake_episode(seed: int) -> dict | None:
    """Seeds divisible by 3 fail; the rest give a 2-step episode tagged with the seed."""
    if seed % 3 == 0:
        return None
    z = np.zeros((2, 2))
    return {"seed": seed, "init_state": np.zeros(8), "max_reward": 1.0, "actions": z + seed,
            "keypoints": np.zeros((2, 28)), "agent_pos": z, "block_poses": np.zeros((2, 6)),
            "state": np.zeros((2, 8)), "plan_start": np.ones(2, np.uint8)}


def _fake_run(args: tuple) -> tuple[int, dict | None]:
    seed = args[0]
    if seed == 1000:  # the first seed is the slowest: every later result arrives before it
        time.sleep(1.0)
    return seed, _fake_episode(seed)


def test_seed_prefix_keeps_seed_order_whatever_the_arrival_order():
    rng = np.random.default_rng(0)
    seeds = [s for s in range(10, 40) if s != 17]  # 17 plays a skipped (test) seed
    order = rng.permutation(seeds)
    p = _SeedPrefix(10, skip={17})
    for s in order:
        p.add(int(s), _fake_episode(int(s)))
    ok = [s for s in seeds if s % 3]
    assert [d["seed"] for d in p.successes] == ok and p.attempted == len(seeds)
    assert p.arrived_successes == len(ok)
    # the 5th success is seed 16 (10, 11, 13, 14, 16): 7 seeds tried up to it (10..16)
    assert ok[4] == 16 and p.attempted_for(5) == 7


def test_seed_prefix_waits_for_a_missing_seed():
    p = _SeedPrefix(0, skip=set())
    p.add(2, _fake_episode(2))
    p.add(1, _fake_episode(1))
    assert p.successes == [] and p.attempted == 0 and p.arrived_successes == 2
    p.add(0, None)
    assert [d["seed"] for d in p.successes] == [1, 2] and p.attempted == 3


def test_generate_demos_with_workers_takes_the_first_successful_seeds(tmp_path, monkeypatch):
    monkeypatch.setattr(demos_mod, "_run", _fake_run)
    monkeypatch.setattr(demos_mod, "_worker_policy", lambda *a: None)
    out = tmp_path / "d.hdf5"
    summary = generate_demos(out, episodes=5, seed_start=1000, workers=2, progress=False)
    # from 1000 up, 1002 and 1005 (multiples of 3) fail: the first 5 successes span 7 seeds
    with h5py.File(out, "r") as f:
        got = [int(f["data"][f"demo_{i}"].attrs["seed"]) for i in range(len(f["data"]))]
    assert got == [1000, 1001, 1003, 1004, 1006]
    assert summary["demos"] == 5 and summary["attempted"] == 7
    assert summary["success_rate"] == pytest.approx(5 / 7)


def test_impatient_gives_up_in_phase_one_unless_the_first_block_is_only_refined():
    from policy.pushl.demos import _GiveUp, _Impatient

    class Expert:
        phase, refining, planned = 1, False, True

        def reset(self):
            pass

        def act(self, obs, env):
            return np.zeros(2)

    class Env:
        steps = 280

    ex = Expert()
    pol = _Impatient(ex, 280)
    with pytest.raises(_GiveUp):
        pol.act(None, Env())
    ex.refining = True  # phase 1 only because a placing push in contact goes on
    assert pol.act(None, Env()).tolist() == [0.0, 0.0] and pol.plan_start == [True]
    ex.phase, ex.refining = 2, False
    Env.steps = 279
    assert pol.act(None, Env()).shape == (2,)


def test_generate_demos_passes_the_starts_to_each_episode_and_records_them(tmp_path, monkeypatch):
    import json

    seen: list[tuple] = []

    def run(args: tuple) -> tuple[int, dict | None]:
        seen.append(args)
        return args[0], _fake_episode(args[0])

    monkeypatch.setattr(demos_mod, "_run", run)
    monkeypatch.setattr(demos_mod, "_worker_policy", lambda *a: None)
    out = tmp_path / "ia.hdf5"
    generate_demos(out, episodes=2, seed_start=2000, workers=1, progress=False, starts="independent-angles")
    # 2001 fails (a multiple of 3): the two demonstrations are seeds 2000 and 2002
    assert [a[0] for a in seen] == [2000, 2001, 2002] and {a[-1] for a in seen} == {"independent-angles"}
    with h5py.File(out, "r") as f:
        assert json.loads(f["data"].attrs["env_args"])["starts"] == "independent-angles"


@pytest.mark.parametrize("kw, words", [
    ({"starts": "tilted"}, ["--starts", "independent-angles", "tilted"]),
    ({"starts": "independent-angles", "seed_start": 40}, ["--seed-start 40", "> 50"]),
])
def test_generate_demos_refuses_bad_starts_before_any_episode(tmp_path, monkeypatch, kw, words):
    from s2r.core.errors import S2RError

    monkeypatch.setattr(demos_mod, "_run", lambda a: pytest.fail("an episode ran"))
    kw = {"seed_start": 2000, **kw}
    with pytest.raises(S2RError) as e:
        generate_demos(tmp_path / "x.hdf5", episodes=1, workers=1, progress=False, **kw)
    assert all(w in str(e.value) for w in words) and not (tmp_path / "x.hdf5").exists()


def test_episode_start_gives_the_spec_reset_or_each_block_its_own_angle():
    from policy.pushl.task import episode_start, independent_angles_state, reset_state

    assert episode_start(1234) == {"seed": 1234}
    ia = episode_start(1234, "independent-angles")["init_state"]
    spec = reset_state(1234)
    assert np.array_equal(ia, independent_angles_state(1234))
    assert np.array_equal(np.delete(ia, 5), np.delete(spec, 5)) and ia[5] != spec[5]
    with pytest.raises(ValueError, match="starts must be one of"):
        episode_start(1234, "wall")


def test_the_committed_independent_angle_demonstrations_start_where_their_seeds_say():
    from pathlib import Path

    from policy.pushl.demos import read_demos
    from policy.pushl.task import independent_angles_state

    path = Path(__file__).resolve().parent.parent / "fixtures" / "demos" / "pushl_expert_ia_10800_10968.hdf5"
    demos, env_args = read_demos(path)
    seeds = [d["seed"] for d in demos]
    assert len(demos) == 120 and seeds == sorted(set(seeds)) and 10800 <= seeds[0] and seeds[-1] <= 10968
    assert [m["starts"] for m in env_args["merged_from"]] == ["independent-angles"] * 2  # two merged runs
    for d in demos[:: 20]:
        assert np.allclose(d["init_state"], independent_angles_state(d["seed"]))
        assert d["plan_start"][0] == 1 and len(d["plan_start"]) == len(d["actions"])
    assert sum(len(d["actions"]) for d in demos) == 29377


def test_near_goal_starts_put_both_blocks_by_the_goal_apart_and_unsolved():
    import shapely.geometry as sg

    from policy.pushl.task import (
        BLOCK_NAMES, NEAR_GOAL_HALF_WIDTH, _polygon, episode_start, evaluate_poses, near_goal_state,
    )
    from transforms.blocks import PUSHER_RADIUS, goal_rectangle_centre
    from transforms.sim_mapping import wrap_angle

    c = goal_rectangle_centre()
    angle_gaps = []
    for seed in range(11031, 11081):
        s = near_goal_state(seed)
        assert s.shape == (8,) and np.array_equal(s, near_goal_state(seed))  # deterministic
        assert np.array_equal(episode_start(seed, "near-goal")["init_state"], s)
        poses = s[:6].reshape(2, 3)
        assert np.all(np.abs(poses[:, :2] - c) <= NEAR_GOAL_HALF_WIDTH)
        b0, b1 = (_polygon(n, p) for n, p in zip(BLOCK_NAMES, poses))
        assert not b0.intersects(b1)
        assert min(b0.distance(sg.Point(*s[6:])), b1.distance(sg.Point(*s[6:]))) > PUSHER_RADIUS + 2.0
        assert not evaluate_poses(poses)["success"]
        angle_gaps.append(abs(wrap_angle(poses[0, 2] - poses[1, 2])))
    # each block at its own angle: the two angles differ (the SPEC reset gives one angle to both)
    assert np.median(angle_gaps) > 0.5
    with pytest.raises(ValueError, match="must be >= 0"):
        near_goal_state(-1)


def test_the_committed_near_goal_demonstrations_start_where_their_seeds_say():
    from pathlib import Path

    from policy.pushl.demos import read_demos
    from policy.pushl.task import near_goal_state

    path = Path(__file__).resolve().parent.parent / "fixtures" / "demos" / "pushl_expert_near_11031_11166.hdf5"
    demos, env_args = read_demos(path)
    seeds = [d["seed"] for d in demos]
    assert len(demos) == 120 and seeds == sorted(set(seeds)) and seeds[0] == 11031 and seeds[-1] == 11166
    assert env_args["starts"] == "near-goal" and env_args["attempted"] == 136
    for d in demos[:: 20]:
        assert np.allclose(d["init_state"], near_goal_state(d["seed"]))
        assert d["plan_start"][0] == 1 and len(d["plan_start"]) == len(d["actions"])
    assert sum(len(d["actions"]) for d in demos) == 28989
