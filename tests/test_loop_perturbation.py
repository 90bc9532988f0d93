"""Scripted perturbations (s2r.loop.perturbation): each kind moves the blocks exactly as its
world-frame definition says, never into the other block, the pusher or a wall; the twin
places them exactly in both physics; perception re-acquires a moved block within
REACQUIRE_FRAMES frames; the run's JSON and recording mark each one."""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from s2r.loop.perturbation import (
    CLEARANCE_M,
    FAR_WALL_CLEARANCE_M,
    KINDS,
    OperatorPrompter,
    Perturbation,
    PerturbationSchedule,
    PerturbationSpecError,
    cog_world,
    parse_perturbation,
    placement_problem,
    plan_perturbation,
    recovery_report,
    run_plain_episode,
)
from transforms.blocks import BLOCK_NAMES
from transforms.sim_mapping import SimMapping

#: The stated re-acquisition bound: a moved block is re-acquired within this many frames.
REACQUIRE_FRAMES = 2

#: Blocks apart in mid-arena, the pusher below L0, moving +u in the last step.
STATE = np.array([200.0, 200.0, 0.3, 330.0, 330.0, -0.4, 190.0, 150.0])
PREV_PUSHER = np.array([180.0, 150.0])
MAPPINGS = [SimMapping(), SimMapping(scale=0.0012, rotation=math.radians(90), offset_xy=(0.05, -0.02))]


def _cogs(m, state):
    return {b: cog_world(m, b, state[3 * k : 3 * k + 3]) for k, b in enumerate(BLOCK_NAMES)}


def _after(ev, state):
    s = state.copy()
    for b, p in ev.new_poses_sim.items():
        k = BLOCK_NAMES.index(b)
        s[3 * k : 3 * k + 3] = p
    return s


# --- the grammar --------------------------------------------------------------------------
def test_parse_round_trip_and_defaults():
    p = parse_perturbation("along@r0.5:block=l1,mm=-50,deg=10")
    assert (p.kind, p.step, p.min_reward, p.block, p.mm, p.deg) == ("along", None, 0.5, "L1", -50.0, 10.0)
    assert parse_perturbation(p.text()) == p
    q = parse_perturbation("far@12:x=-120,y=100")
    assert q.step == 12 and q.to_mm == (-120.0, 100.0) and parse_perturbation(q.text()) == q
    assert parse_perturbation("squeeze@3").distance_mm == 40.0
    assert parse_perturbation("separate@3").distance_mm == 80.0


@pytest.mark.parametrize("text, msg", [
    ("jiggle@3", "unknown kind 'jiggle'"),
    ("separate", "expected KIND@STEP"),
    ("separate@0", "integer >= 1"),
    ("separate@-3", "the trigger must be"),
    ("separate@r1.5", "(0, 1)"),
    ("separate@3:mm=0", "mm must be in (0, 300]"),
    ("separate@3:mm=-5", "mm must be in (0, 300]"),
    ("along@3:mm=400", "mm must be in [-300, 300], not 0"),
    ("squeeze@3:block=L0", "squeeze takes deg, mm, not block"),
    ("far@3:mm=40", "far takes block, deg, x, y, not mm"),
    ("far@3:x=10", "both x and y"),
    ("separate@3:deg=200", "deg must be in [-180, 180]"),
    ("separate@3:block=L2", "block must be one of L0, L1"),
    ("separate@3:mm=nan", "mm must be finite"),
    ("separate@3:speed=2", "unknown key 'speed'"),
    ("separate@3:mm=3,mm=4", "mm given twice"),
    ("separate@3:mm", "is not KEY=VALUE"),
])
def test_bad_specs_are_refused_in_one_line(text, msg):
    with pytest.raises(PerturbationSpecError) as exc:
        parse_perturbation(text)
    assert msg in str(exc.value) and "\n" not in str(exc.value)


# --- each kind, exactly as defined (world frame, any mapping) ------------------------------
@pytest.mark.parametrize("m", MAPPINGS, ids=["default", "rotated"])
def test_separate_moves_the_block_straight_away_from_the_other(m):
    ev = plan_perturbation(Perturbation("separate", step=1, block="L1", mm=50, deg=20), STATE, m)
    assert ev.applied and ev.applied_mm == 50 and ev.blocks == ["L1"]
    c0, c1 = _cogs(m, STATE), _cogs(m, _after(ev, STATE))
    u = (c0["L1"] - c0["L0"]) / np.linalg.norm(c0["L1"] - c0["L0"])
    assert np.allclose(c1["L1"] - c0["L1"], 0.050 * u, atol=1e-12)
    assert np.isclose(ev.new_poses_sim["L1"][2], STATE[5] + math.radians(20))
    assert np.allclose(c1["L0"], c0["L0"]) and "L0" not in ev.new_poses_sim


@pytest.mark.parametrize("m", MAPPINGS, ids=["default", "rotated"])
def test_along_moves_the_block_along_the_pushers_travel(m):
    ev = plan_perturbation(Perturbation("along", step=1, mm=40), STATE, m, PREV_PUSHER)
    assert ev.blocks == ["L0"]  # nearest the pusher
    c0, c1 = _cogs(m, STATE), _cogs(m, _after(ev, STATE))
    travel = m.sim_to_world_xy(STATE[6:8]) - m.sim_to_world_xy(PREV_PUSHER)
    assert np.allclose(c1["L0"] - c0["L0"], 0.040 * travel / np.linalg.norm(travel), atol=1e-12)
    # a still pusher: the direction from the pusher to the block
    ev = plan_perturbation(Perturbation("along", step=1, mm=-10), STATE, m, STATE[6:8])
    c1 = _cogs(m, _after(ev, STATE))
    u = c0["L0"] - m.sim_to_world_xy(STATE[6:8])
    assert np.allclose(c1["L0"] - c0["L0"], -0.010 * u / np.linalg.norm(u), atol=1e-12)


@pytest.mark.parametrize("m", MAPPINGS, ids=["default", "rotated"])
def test_squeeze_brings_both_centres_closer_by_mm(m):
    ev = plan_perturbation(Perturbation("squeeze", step=1, mm=30, deg=-15), STATE, m)
    assert ev.applied and ev.blocks == ["L0", "L1"] and ev.applied_mm == 30
    c0, c1 = _cogs(m, STATE), _cogs(m, _after(ev, STATE))
    u = (c0["L1"] - c0["L0"]) / np.linalg.norm(c0["L1"] - c0["L0"])
    assert np.allclose(c1["L0"] - c0["L0"], 0.015 * u) and np.allclose(c1["L1"] - c0["L1"], -0.015 * u)
    assert np.isclose(np.linalg.norm(c0["L1"] - c0["L0"]) - np.linalg.norm(c1["L1"] - c1["L0"]), 0.030)
    for k, b in enumerate(BLOCK_NAMES):
        assert np.isclose(ev.new_poses_sim[b][2], STATE[3 * k + 2] - math.radians(15))


@pytest.mark.parametrize("m", MAPPINGS, ids=["default", "rotated"])
def test_far_relocates_to_the_farthest_free_spot_or_the_given_one(m):
    ev = plan_perturbation(Perturbation("far", step=1, block="L1"), STATE, m)
    after = _after(ev, STATE)
    c0, c1 = _cogs(m, STATE), _cogs(m, after)
    assert np.isclose(ev.new_poses_sim["L1"][2], STATE[5])  # yaw kept
    assert np.allclose(np.round(c1["L1"] / 0.010), c1["L1"] / 0.010, atol=1e-6)  # on the 10 mm grid
    assert ev.moved_mm["L1"] > 250
    assert placement_problem(m, {b: after[3 * k : 3 * k + 3] for k, b in enumerate(BLOCK_NAMES)}, after[6:8], ["L1"],
                             FAR_WALL_CLEARANCE_M) is None
    ev = plan_perturbation(Perturbation("far", step=1, block="L1", to_mm=(-100.0, 80.0), deg=30), STATE, m)
    c1 = _cogs(m, _after(ev, STATE))
    assert np.allclose(c1["L1"], [-0.100, 0.080], atol=1e-12)
    assert np.isclose(ev.new_poses_sim["L1"][2], STATE[5] + math.radians(30))


def test_never_inside_the_other_block_the_pusher_or_a_wall():
    """Over many states and all kinds: the placed blocks are free (the motion shortened when
    needed), or the perturbation is not applied and says why."""
    from policy.pushl.task import reset_state

    m, rs = SimMapping(), np.random.RandomState(0)
    n_short = 0
    for seed in range(100000, 100040):
        s = reset_state(seed)
        for kind in KINDS:
            mm = None if kind == "far" else float(rs.choice([20, 80, 250]))
            spec = Perturbation(kind, step=1, mm=mm, deg=float(rs.uniform(-90, 90)))
            ev = plan_perturbation(spec, s, m, s[6:8] + rs.normal(0, 10, 2))
            if not ev.applied:
                assert ev.reason
                continue
            after = _after(ev, s)
            poses = {b: after[3 * k : 3 * k + 3] for k, b in enumerate(BLOCK_NAMES)}
            assert placement_problem(m, poses, after[6:8], ev.blocks) is None, (seed, kind)
            n_short += ev.applied_mm is not None and ev.applied_mm < ev.requested_mm
    assert n_short > 0  # the wall / block cases were exercised


def test_shortened_against_a_wall():
    s = np.array([100.0, 60.0, 0.0, 300.0, 300.0, 0.0, 400.0, 400.0])  # L0 near the bottom-left corner
    ev = plan_perturbation(Perturbation("separate", step=1, block="L0", mm=200), s, SimMapping())
    assert ev.applied and 0 < ev.applied_mm < 200 and "shortened" in ev.reason
    from transforms.blocks import outline_at

    # nothing within 1 mm of the walls' inner faces (5 + 2 units: here the left and bottom walls)
    assert outline_at("L0", ev.new_poses_sim["L0"]).min() >= 7 + CLEARANCE_M * 1000 - 1e-9
    # and the next larger fraction (5% more) would have crossed it: the largest free one was taken
    from s2r.loop.perturbation import moved_pose

    u = cog_world(SimMapping(), "L0", s[0:3]) - cog_world(SimMapping(), "L1", s[3:6])
    bigger = moved_pose(SimMapping(), "L0", s[0:3], (ev.applied_mm + 10) * 1e-3 * u / np.linalg.norm(u), 0.0)
    assert outline_at("L0", bigger).min() < 7 + CLEARANCE_M * 1000


# --- triggers, waiting, recovery ----------------------------------------------------------
def test_schedule_step_and_score_triggers_and_waiting():
    from policy.pushl.task import GOAL_POSES

    goal_l0 = np.array([*GOAL_POSES[0], 100.0, 400.0, 0.0, 450.0, 60.0])
    sched = PerturbationSchedule([Perturbation("far", step=3), Perturbation("separate", min_reward=0.4)])
    assert sched.due(1, STATE) == []
    assert [p.kind for _, p in sched.due(3, STATE)] == ["far"]
    assert [p.kind for _, p in sched.due(4, goal_l0)] == ["far", "separate"]  # far not applied yet: still due
    sched.applied(0)
    assert [i for i, _ in sched.due(5, STATE)] == [1] and sched.due_since[1] == 4
    sched.applied(1)
    assert sched.due(6, goal_l0) == [] and sched.leftovers() == []


def test_recovery_is_the_first_step_back_at_the_score_before():
    ev = plan_perturbation(Perturbation("separate", step=2, block="L0"), STATE, step=2)
    ev.score_before, ev.score_after = 0.5, 0.1
    rewards = [0.4, 0.5, 0.1, 0.3, 0.49, 0.52, 0.6]
    recovery_report([ev], rewards, [False] * 7)
    assert ev.recovery_steps == 4 and ev.recovered and ev.success_by_end is False
    recovery_report([ev], rewards[:5], [False] * 4 + [True])  # success counts as recovered
    assert ev.recovery_steps == 3 and ev.success_by_end
    recovery_report([ev], rewards[:5], [False] * 5)
    assert ev.recovery_steps is None and not ev.recovered


def test_plain_simulation_episode_with_the_expert():
    from policy.pushl.policy import load_policy

    out = run_plain_episode(load_policy("expert"), [parse_perturbation("far@r0.4")], seed=100000, max_steps=500)
    (ev,) = out["perturbations"]
    assert ev["applied"] and ev["score_after"] < ev["score_before"]
    assert out["success"] and ev["recovered"] and ev["recovery_steps"] > 0


def test_operator_is_told_and_the_prompt_waits():
    asked, buf = [], io.StringIO()
    op = OperatorPrompter([parse_perturbation("separate@2:block=L1")], SimMapping(), prompt=True, stream=buf,
                          ask=lambda msg: asked.append(msg))
    rec = SimpleNamespace(step=1, perceived_state=STATE, reward=0.0, success=False)
    assert op(rec) == [] and not asked
    (ev,) = op(SimpleNamespace(step=2, perceived_state=STATE, reward=0.0, success=False))
    assert ev.operator and asked and "operator: perturb now (separate@2:block=L1" in buf.getvalue()
    assert "L1 to (" in buf.getvalue()
    assert op.report([rec, rec])[0]["spec"] == "separate@2:block=L1"


# --- the twin: exact poses in both physics, re-acquisition through the cameras ------------
@pytest.fixture(scope="module")
def tables():
    from s2r.loop.session import SessionConfig, SyntheticSession

    out = {}
    for physics in ("pushl", "mujoco"):
        out[physics] = SyntheticSession(SessionConfig(policy="expert", physics=physics, sensor_noise=True,
                                                      shadows=False))
    yield out
    for s in out.values():
        s.close()


START = np.array([330.0, 180.0, 0.5, 180.0, 330.0, 2.0, 250.0, 420.0])


@pytest.mark.parametrize("physics", ["pushl", "mujoco"])
@pytest.mark.parametrize("kind", KINDS)
def test_each_kind_places_the_blocks_exactly_in_the_twin(tables, physics, kind):
    session = tables[physics]
    session.start(START)
    table = session.table
    s0 = table.sim_state()
    ev = plan_perturbation(Perturbation(kind, step=1, deg=12.0), s0, table.mapping, s0[6:8] - [10, 0], 1)
    assert ev.applied
    s1 = table.place_blocks(ev.new_poses_sim)
    want = _after(ev, s0)
    assert np.allclose(s1[6:8], s0[6:8], atol=1e-12)  # the pusher is not touched
    for k, b in enumerate(BLOCK_NAMES):
        assert np.allclose(s1[3 * k : 3 * k + 2], want[3 * k : 3 * k + 2], atol=1e-9), (b, s1, want)
        assert abs(math.remainder(s1[3 * k + 2] - want[3 * k + 2], 2 * math.pi)) < 1e-9
        # and the MuJoCo scene the cameras render shows them there (world frame, mm / deg)
        x, y, yaw = table.scene.block_pose2d(b)
        ex, ey, eyaw = ev.poses_after[b]
        assert abs(x * 1e3 - ex) < 1e-3 and abs(y * 1e3 - ey) < 1e-3
        assert abs(math.remainder(math.degrees(yaw) - eyaw, 360)) < 1e-3


@pytest.mark.parametrize("kind, params", [("separate", "mm=80"), ("separate", "mm=20"), ("along", "mm=60,deg=30"),
                                          ("squeeze", "mm=40"), ("far", "")])
def test_perception_reacquires_a_moved_block_within_the_stated_frames(tables, kind, params):
    from perception.estimator import BlockPoseEstimator

    session = tables["pushl"]
    session.start(START)
    table, est = session.table, BlockPoseEstimator(session.rig)
    first = est.estimate(table.capture())
    assert all(first[b].found for b in BLOCK_NAMES)
    s0 = table.sim_state()
    spec = parse_perturbation(f"{kind}@1" + (f":{params}" if params else ""))
    ev = plan_perturbation(spec, s0, table.mapping, s0[6:8] - [10, 0], 1)
    assert ev.applied
    truth = table.place_blocks(ev.new_poses_sim)
    perceived, truths = [], []
    for _ in range(REACQUIRE_FRAMES):
        e = est.estimate(table.capture())
        perceived.append(np.concatenate([table.mapping.world_to_sim_pose2d(e[b].pose2d) for b in BLOCK_NAMES] + [truth[6:8]]))
        truths.append(truth)
    from s2r.loop.perturbation import reacquire_frames

    for b in ev.blocks:
        n = reacquire_frames(b, 0, perceived, truths, table.mapping)
        assert n is not None and n <= REACQUIRE_FRAMES, (kind, b, perceived, truth)


def test_run_json_and_recording_mark_each_perturbation(tmp_path, monkeypatch):
    from s2r.cli import main

    monkeypatch.chdir(tmp_path)
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["run", "--policy", "expert", "--seed", "100000", "--max-steps", "7", "--no-shadows", "--json",
                   "--perturb", "far@2", "--perturb", "squeeze@4:mm=20", "--perturb", "separate@r0.99",
                   "--rrd", "p.rrd"])
    assert rc == 0
    ep = json.loads(buf.getvalue())["per_episode"][0]
    far, squeeze, never = ep["perturbations"]
    assert far["applied"] and far["step"] == 2 and far["moved_mm"][far["blocks"][0]] > 200
    assert squeeze["applied"] and squeeze["step"] == 4 and squeeze["blocks"] == ["L0", "L1"]
    for ev in (far, squeeze):
        assert all(n is not None and n <= REACQUIRE_FRAMES for n in ev["reacquire_frames"].values()), ev
        assert ev["recovery_steps"] is not None and ev["success_by_end"] is False
    assert not never["applied"] and "before the trigger" in never["reason"]
    cli = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    if os.access(cli, os.X_OK):
        out = subprocess.run([cli, "rrd", "print", "p.rrd"], capture_output=True, text=True, timeout=60)
        assert out.returncode == 0
        for entity in ("/events/perturbation", "/world/perturbation", "/loop/perturbation"):
            assert entity in out.stdout, entity


def test_playback_only_tells_the_operator(tmp_path, monkeypatch, capsys):
    from s2r.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["synth", "record", "--out", "r.h5", "--frames", "3"]) == 0
    capsys.readouterr()
    rig = str(Path(__file__).resolve().parent.parent / "fixtures" / "rig_synthetic.yaml")
    assert main(["run", "--scene", "playback", "--rig", rig, "--recording", "r.h5", "--policy", "expert",
                 "--perturb", "squeeze@1:mm=20", "--json"]) == 0
    cap = capsys.readouterr()
    (ev,) = json.loads(cap.out)["perturbations"]
    assert ev["operator"] and ev["step"] == 1 and "told the operator" in ev["reason"]
    assert "operator: perturb now (squeeze@1:mm=20, after step 1): push both blocks 20 mm closer together" in cap.err
