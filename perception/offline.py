"""Offline estimation of a recording: checks first, then stream frames -> poses file.

Used by ``s2r estimate``. Everything that can be checked before the first frame is
estimated is checked (recording layout, rig cameras, extrinsics, image sizes, depth
present), so a bad input fails fast with a message naming the file / camera / field;
a frame that cannot be estimated (block out of view, a dead camera later on) is
stored as "lost", never a crash half-way. The output file is written atomically.
"""

from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from perception.config import PerceptionConfig
from s2r.core import interrupts
from s2r.core.errors import ConfigError, S2RError
from transforms.rig import Rig, WorkspaceBox, load_rig
from transforms.sim_mapping import wrap_angle
from s2r.core.yaml_file import load_yaml


@dataclass
class ErrorStats:
    """Per-frame pose errors against truth, over found frames (translation mm, yaw deg)."""

    trans_mm: list[float] = field(default_factory=list)
    yaw_deg: list[float] = field(default_factory=list)

    def add(self, T_est: NDArray[np.float64], T_true: NDArray[np.float64]) -> None:
        if not (np.all(np.isfinite(T_est)) and np.all(np.isfinite(T_true))):
            return
        self.trans_mm.append(float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]) * 1e3))
        y_e = math.atan2(T_est[1, 0], T_est[0, 0])
        y_t = math.atan2(T_true[1, 0], T_true[0, 0])
        self.yaw_deg.append(abs(math.degrees(wrap_angle(y_e - y_t))))

    def summary(self) -> dict[str, float | None]:
        def q(v: list[float], p: float) -> float | None:
            return float(np.quantile(v, p)) if v else None

        return {
            "trans_err_mm_median": q(self.trans_mm, 0.5),
            "trans_err_mm_p95": q(self.trans_mm, 0.95),
            "yaw_err_deg_median": q(self.yaw_deg, 0.5),
            "yaw_err_deg_p95": q(self.yaw_deg, 0.95),
        }


def rig_for_recording(reader: Any, rig_path: str | os.PathLike | None) -> Rig:
    """The rig to use: the rig file if given (it takes precedence, SPEC 4), else the
    recording's own camera models with ``T_world_cam``. Every camera of the recording
    must be in the rig with the same image size."""
    if rig_path is not None:
        rig = load_rig(rig_path)
        cams = reader.with_rig(rig)  # raises naming the missing camera
        for name, c in cams.items():
            rc = reader.cameras[name]
            if (c.width, c.height) != (rc.width, rc.height):
                raise ConfigError(
                    f"{reader.path}: camera '{name}' images are {rc.width}x{rc.height} but rig {rig.source} "
                    f"says {c.width}x{c.height}"
                )
        return Rig(cameras=cams, T_world_base=rig.T_world_base, tcp_offset_m=rig.tcp_offset_m,
                   sim_mapping=rig.sim_mapping, workspace=rig.workspace, extra=rig.extra, source=rig.source)
    missing = [n for n, c in reader.cameras.items() if c.T_world_cam is None]
    if missing:
        raise ConfigError(
            f"{reader.path}: camera(s) {', '.join(missing)} have no attribute T_world_cam; pass --rig RIG"
        )
    return Rig(cameras=dict(reader.cameras), workspace=WorkspaceBox(), source=f"{reader.path} (camera attributes)")


def config_for(rig: Rig, config_path: str | os.PathLike | None, registration: str | None = None) -> PerceptionConfig:
    """Perception config: the ``perception`` key of a YAML file (or the whole file), else the
    rig's ``perception`` key, else defaults; ``registration`` overrides."""

    d: Any = None
    if config_path is not None:
        p = Path(config_path)
        doc = load_yaml(p, "perception config")
        d = doc.get("perception", doc) if isinstance(doc, dict) else doc
        where = f"{p}: perception"
    else:
        d = rig.extra.get("perception")
        where = f"{rig.source}: perception"
    cfg = PerceptionConfig.from_dict(d, where=where)
    if registration is not None:
        cfg = PerceptionConfig.from_dict({**_cfg_dict(cfg), "registration": registration}, where=where)
    return cfg


def _cfg_dict(cfg: PerceptionConfig) -> dict[str, Any]:
    from dataclasses import fields

    d = {f.name: getattr(cfg, f.name) for f in fields(cfg)}
    d["colors"] = {k: v.to_dict() for k, v in cfg.colors.items()}
    return d


def check_first_frame(reader: Any, skip: set[str], index: int = 0) -> None:
    """Fail before work starts when a camera's depth in the first frame to estimate is all zero."""
    fr = reader.frame(index)
    dead = [n for n, v in fr.views.items() if n not in skip and not np.any(v.depth)]
    if dead:
        raise ConfigError(
            f"{reader.path}: camera(s) {', '.join(dead)} have all-zero depth in frame {index} "
            "(no measurement at all: check the depth stream); use --skip-camera NAME to estimate without them"
        )


def estimate_recording(
    recording: str | os.PathLike,
    out: str | os.PathLike,
    rig_path: str | os.PathLike | None = None,
    config_path: str | os.PathLike | None = None,
    rrd: str | os.PathLike | None = None,
    registration: str | None = None,
    skip_cameras: tuple[str, ...] = (),
    start: int = 0,
    stop: int | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Estimate every frame of ``recording`` and write the poses file ``out`` (SPEC 6).

    Returns the metrics (``frames``, ``found_fraction`` per block, latency, and when
    the recording has truth the error statistics over both blocks and per block)."""
    from tqdm import tqdm

    from perception.estimator import BlockPoseEstimator
    from perception.posesfile import PosesWriter
    from s2r.recording import RecordingReader

    rec_p, out_p = Path(recording), Path(out)
    if out_p.exists() and rec_p.exists() and out_p.resolve() == rec_p.resolve():
        raise ConfigError(f"--out {out_p} is the recording itself; choose another output file")
    with RecordingReader(rec_p) as reader:
        if reader.num_frames == 0:
            raise ConfigError(f"{reader.path}: the recording has no frames")
        unknown = set(skip_cameras) - set(reader.cameras)
        if unknown:
            raise ConfigError(f"--skip-camera {', '.join(sorted(unknown))}: not in {reader.path} "
                              f"(cameras: {', '.join(reader.cameras)})")
        rig = rig_for_recording(reader, rig_path)
        cams = [c for c in reader.camera_names if c not in skip_cameras]
        if not cams:
            raise ConfigError("every camera is skipped; nothing to estimate from")
        rig = Rig(cameras={c: rig.cameras[c] for c in cams}, T_world_base=rig.T_world_base,
                  tcp_offset_m=rig.tcp_offset_m, sim_mapping=rig.sim_mapping, workspace=rig.workspace,
                  extra=rig.extra, source=rig.source)
        cfg = config_for(rig, config_path, registration)
        idx = range(*slice(start, stop).indices(reader.num_frames))
        if len(idx) == 0:
            raise ConfigError(f"frame range {start}:{stop} selects no frames (N = {reader.num_frames})")
        check_first_frame(reader, set(skip_cameras), idx[0])
        est = BlockPoseEstimator(rig, cfg)
        truth_names = set(reader.truth_block_names)
        stats_all = ErrorStats()
        stats = {b: ErrorStats() for b in cfg.blocks if b in truth_names}
        found = {b: 0 for b in cfg.blocks}
        lat: list[float] = []
        failed = 0
        viz = None
        attrs = {"recording": str(rec_p), "rig": str(rig.source), "registration": cfg.registration,
                 "cameras": ",".join(cams)}
        bar = tqdm(idx, desc="estimate", unit="frame", file=sys.stderr, disable=not progress)
        try:
            if rrd is not None:  # inside the try: an interruption right here still removes its temporary
                from perception.viz import RerunLogger

                viz = RerunLogger(rrd, rig)
            with PosesWriter(out_p, cfg.blocks, attrs) as w:
                for i in bar:
                    interrupts.check()
                    try:
                        fr = reader.frame(i, cams)
                    except (OSError, KeyError, ValueError) as exc:
                        raise S2RError(f"{reader.path}: cannot read frame {i} ({exc})") from None
                    t0 = time.perf_counter()
                    try:
                        res = est.estimate(fr)
                    except S2RError:
                        raise
                    except Exception as exc:  # never die half-way: the frame is stored as lost
                        failed += 1
                        if failed <= 3:
                            print(f"estimate: frame {i}: {type(exc).__name__}: {exc} (stored as lost)", file=sys.stderr)
                        est.reset()
                        res = {}
                    dt = (time.perf_counter() - t0) * 1e3
                    lat.append(dt)
                    w.append(fr.stamp, i, res, dt)
                    for b, e in res.items():
                        found[b] += int(e.found)
                        if fr.truth is not None and b in stats and e.found:
                            stats[b].add(e.T_world_block, fr.truth.blocks[b])
                            stats_all.add(e.T_world_block, fr.truth.blocks[b])
                    if viz is not None:
                        viz.log_frame(i, fr.stamp, fr, res, est)
                    bar.set_postfix_str(f"{dt:.0f} ms " + " ".join(f"{b}:{'ok' if e.found else '--'}" for b, e in res.items()))
            if viz is not None:
                viz.close()
                viz = None
        finally:
            bar.close()
            if viz is not None:
                viz.abort()
        n = len(idx)
        metrics: dict[str, Any] = {
            "recording": str(rec_p),
            "out": str(out_p),
            "frames": n,
            "cameras": cams,
            "registration": cfg.registration,
            "found_fraction": {b: found[b] / n for b in cfg.blocks},
            "latency_ms_median": float(np.median(lat)),
            "latency_ms_p90": float(np.quantile(lat, 0.9)),
            "latency_ms_first": float(lat[0]),
            "frames_failed": failed,
        }
        if stats:
            metrics.update(stats_all.summary())
            metrics["per_block"] = {b: s.summary() for b, s in stats.items()}
        if rrd is not None:
            metrics["rrd"] = str(rrd)
        return metrics
