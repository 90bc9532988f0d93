"""Rerun recording of a closed-loop run: what perception logs (images, fused cloud, block
models, keypoints) plus the policy's targets, the true state (synthetic) and the robot.

Entities added to :class:`perception.viz.RerunLogger`'s: ``world/pusher`` (tip from FK),
``world/target`` (the commanded target at push height), ``sim/state/perceived`` and
``sim/state/true`` (keypoints, sim units), ``robot/q/<joint>`` scalars,
``loop/<stage>_ms`` latencies, and each scripted perturbation at the step after which it
was applied: ``events/perturbation`` (a text log line: spec, what moved, scores),
``world/perturbation`` (arrows from each moved block's centre of gravity before to after)
and the ``loop/perturbation`` scalar (1 at that step).
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from perception.viz import RerunLogger
from policy.pushl.task import observation_from_state
from transforms.rig import Rig


class LoopRerunLogger(RerunLogger):
    """Log each control step of :class:`s2r.loop.runner.ClosedLoop` into an .rrd file."""

    def __init__(self, path: str | os.PathLike, rig: Rig) -> None:
        super().__init__(path, rig, cloud_voxel_m=0.008)
        self.mapping = rig.sim_mapping

    def log_step(self, rec: Any, frame: Any, estimates: Any, session: Any) -> None:
        rr, r = self.rr, self.rec
        self.log_frame(rec.step, rec.stamp, frame, estimates)
        r.set_time("frame", sequence=rec.step)
        tip = self.mapping.sim_to_world_point(rec.perceived_state[6:8])
        target = self.mapping.sim_to_world_point(rec.target)
        r.log("world/pusher", rr.Points3D([tip], radii=0.015, colors=[[90, 90, 90]]))
        r.log("world/target", rr.Points3D([target], radii=0.005, colors=[[255, 0, 0]]))
        obs = observation_from_state(rec.perceived_state)
        r.log("sim/state/perceived", rr.Points2D(obs[:28].reshape(-1, 2), radii=2.0, colors=[[0, 160, 0]]))
        if rec.true_state is not None:
            tru = observation_from_state(rec.true_state)
            r.log("sim/state/true", rr.Points2D(tru[:28].reshape(-1, 2), radii=2.0, colors=[[200, 0, 200]]))
        for ev in getattr(rec, "events", None) or ():
            self.log_perturbation(rec.step, ev)
        q = session.table.robot.get_q()
        for i, v in enumerate(q):
            r.log(f"robot/q/joint{i + 1}", rr.Scalars(float(v)))

    def log_perturbation(self, step: int, ev: Any) -> None:
        """Mark a perturbation event (:class:`s2r.loop.perturbation.PerturbationEvent`) at ``step``."""
        rr, r = self.rr, self.rec
        r.set_time("frame", sequence=int(step))
        moved = ", ".join(f"{b} {mm:.0f} mm" for b, mm in ev.moved_mm.items())
        r.log("events/perturbation", rr.TextLog(
            f"perturbation {ev.spec} after step {step}: {ev.description}; moved {moved}; score "
            f"{ev.score_before:.3f} -> {ev.score_after:.3f}" + (f" ({ev.reason})" if ev.reason else ""), level="WARN"))
        r.log("loop/perturbation", rr.Scalars(1.0))
        z = self.mapping.push_height
        origins, vectors = [], []
        for b in ev.blocks:
            if b in ev.poses_before and b in ev.poses_after:
                from s2r.loop.perturbation import cog_world

                c0 = cog_world(self.mapping, b, self.mapping.world_to_sim_pose2d(_pose_m(ev.poses_before[b])))
                c1 = cog_world(self.mapping, b, self.mapping.world_to_sim_pose2d(_pose_m(ev.poses_after[b])))
                origins.append([c0[0], c0[1], z])
                vectors.append([c1[0] - c0[0], c1[1] - c0[1], 0.0])
        if origins:
            r.log("world/perturbation", rr.Arrows3D(origins=origins, vectors=vectors, colors=[[255, 0, 255]], radii=0.003))


def _pose_m(pose_mm_deg: Any) -> np.ndarray:
    x, y, yaw = pose_mm_deg
    return np.array([x * 1e-3, y * 1e-3, np.radians(yaw)])
