"""Rerun recording of a closed-loop run: what perception logs (images, fused cloud, block
models, keypoints) plus the policy's targets, the true state (synthetic) and the robot.

Entities added to :class:`perception.viz.RerunLogger`'s: ``world/pusher`` (tip from FK),
``world/target`` (the commanded target at push height), ``sim/state/perceived`` and
``sim/state/true`` (keypoints, sim units), ``robot/q/<joint>`` scalars and
``loop/<stage>_ms`` latencies.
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
        q = session.table.robot.get_q()
        for i, v in enumerate(q):
            r.log(f"robot/q/joint{i + 1}", rr.Scalars(float(v)))
