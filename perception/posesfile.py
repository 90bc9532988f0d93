"""Pose estimate files (SPEC section 6), written frame by frame and atomically.

Layout::

    /                                attrs: format = "s2r.poses", version = 1,
                                     status_encoding, recording, rig, registration
    /stamp                           float64 (N,) seconds (of the recording frame)
    /frame_index                     int64 (N,) index of the recording frame
    /latency_ms                      float64 (N,) estimator wall time per frame
    /blocks/<block>/T_world_block    float64 (N, 4, 4), NaN where lost
    /blocks/<block>/pose2d           float64 (N, 3) x, y (m), yaw (rad) in world, NaN where lost
    /blocks/<block>/status           uint8 (N,): 1 = found, 0 = lost (attr ``encoding``)
    /blocks/<block>/keypoints_sim    float64 (N, K, 2) keypoints in the sim frame (sim units)
    /blocks/<block>/quality/fitness  float64 (N,) fraction of block points within the inlier distance
    /blocks/<block>/quality/rmse_m   float64 (N,) point-to-plane inlier RMSE (m)
    /blocks/<block>/quality/n_points int32 (N,) fused points used
    /blocks/<block>/quality/n_cameras int32 (N,) cameras that saw the block
    /blocks/<block>/quality/mode     uint8 (N,): 0 = none, 1 = tracked, 2 = (re)initialised

The file appears at its target only when :meth:`PosesWriter.close` succeeds.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from perception.estimator import STATUS_FOUND, STATUS_LOST, BlockEstimate
from s2r.core.atomic import AtomicH5Writer
from s2r.core.errors import ConfigError
from transforms.blocks import NUM_KEYPOINTS

POSES_FORMAT = "s2r.poses"
POSES_VERSION = 1
STATUS_ENCODING = f"uint8: {STATUS_FOUND} = found, {STATUS_LOST} = lost"
MODE_CODES = {"none": 0, "track": 1, "init": 2}
MODE_ENCODING = "uint8: 0 = none (too few points), 1 = tracked from the previous frame, 2 = (re)initialised"


class PosesWriter(AtomicH5Writer):
    """Append per-frame block estimates to a poses file (resizable datasets, so memory
    stays bounded). Use as a context manager: an exception discards the file."""

    def __init__(self, path: str | os.PathLike, blocks: tuple[str, ...], attrs: Mapping[str, Any] | None = None) -> None:
        super().__init__(path)
        self.blocks = tuple(blocks)
        f = self._f
        f.attrs["format"] = POSES_FORMAT
        f.attrs["version"] = POSES_VERSION
        f.attrs["status_encoding"] = STATUS_ENCODING
        for k, v in (attrs or {}).items():
            f.attrs[k] = v

        def ds(g, name, tail, dtype, fill):
            return g.create_dataset(name, (0,) + tail, dtype, maxshape=(None,) + tail,
                                    chunks=(256,) + tail, fillvalue=fill)

        ds(f, "stamp", (), np.float64, np.nan)
        ds(f, "frame_index", (), np.int64, -1)
        ds(f, "latency_ms", (), np.float64, np.nan)
        for b in self.blocks:
            g = f.create_group(f"blocks/{b}")
            ds(g, "T_world_block", (4, 4), np.float64, np.nan)
            ds(g, "pose2d", (3,), np.float64, np.nan)
            st = ds(g, "status", (), np.uint8, STATUS_LOST)
            st.attrs["encoding"] = STATUS_ENCODING
            ds(g, "keypoints_sim", (NUM_KEYPOINTS, 2), np.float64, np.nan)
            q = g.create_group("quality")
            ds(q, "fitness", (), np.float64, np.nan)
            ds(q, "rmse_m", (), np.float64, np.nan)
            ds(q, "n_points", (), np.int32, 0)
            ds(q, "n_cameras", (), np.int32, 0)
            m = ds(q, "mode", (), np.uint8, 0)
            m.attrs["encoding"] = MODE_ENCODING

    def append(self, stamp: float, frame_index: int, estimates: Mapping[str, BlockEstimate], latency_ms: float) -> None:
        """Append one frame; blocks missing from ``estimates`` are stored as lost."""
        f = self._f
        i = self._n
        n = i + 1

        def put(path: str, value: Any) -> None:
            d = f[path]
            d.resize(n, axis=0)
            d[i] = value

        put("stamp", float(stamp))
        put("frame_index", int(frame_index))
        put("latency_ms", float(latency_ms))
        for b in self.blocks:
            e = estimates.get(b)
            g = f"blocks/{b}"
            if e is None:
                put(f"{g}/T_world_block", np.full((4, 4), np.nan))
                put(f"{g}/pose2d", np.full(3, np.nan))
                put(f"{g}/status", STATUS_LOST)
                put(f"{g}/keypoints_sim", np.full((NUM_KEYPOINTS, 2), np.nan))
                for q, v in (("fitness", np.nan), ("rmse_m", np.nan), ("n_points", 0), ("n_cameras", 0), ("mode", 0)):
                    put(f"{g}/quality/{q}", v)
                continue
            put(f"{g}/T_world_block", e.T_world_block)
            put(f"{g}/pose2d", e.pose2d)
            put(f"{g}/status", e.status)
            put(f"{g}/keypoints_sim", e.keypoints_sim)
            put(f"{g}/quality/fitness", e.fitness)
            put(f"{g}/quality/rmse_m", e.rmse if np.isfinite(e.rmse) else np.nan)
            put(f"{g}/quality/n_points", e.n_points)
            put(f"{g}/quality/n_cameras", e.n_cameras)
            put(f"{g}/quality/mode", MODE_CODES.get(e.mode, 0))
        self._n = n



def read_poses(path: str | os.PathLike) -> dict[str, Any]:
    """Read a poses file into memory: ``{"stamp", "frame_index", "latency_ms", "attrs",
    "blocks": {name: {"T_world_block", "pose2d", "status", "keypoints_sim", "quality": {...}}}}``.
    Raises :class:`ConfigError` naming the file and what is wrong."""
    import h5py

    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"poses file {p} does not exist")
    with h5py.File(p, "r") as f:
        fmt = f.attrs.get("format")
        fmt = fmt.decode() if isinstance(fmt, bytes) else fmt
        if fmt != POSES_FORMAT:
            raise ConfigError(f"{p}: attribute 'format' is {fmt!r}, expected '{POSES_FORMAT}'")
        if int(f.attrs.get("version", -1)) != POSES_VERSION:
            raise ConfigError(f"{p}: attribute 'version' is {f.attrs.get('version')!r}, expected {POSES_VERSION}")
        if "stamp" not in f or "blocks" not in f:
            raise ConfigError(f"{p}: missing '/stamp' or '/blocks'")
        out: dict[str, Any] = {"attrs": dict(f.attrs), "stamp": f["stamp"][()]}
        for k in ("frame_index", "latency_ms"):
            if k in f:
                out[k] = f[k][()]
        out["blocks"] = {}
        for b, g in f["blocks"].items():
            d = {k: g[k][()] for k in ("T_world_block", "pose2d", "status", "keypoints_sim") if k in g}
            if "quality" in g:
                d["quality"] = {k: v[()] for k, v in g["quality"].items()}
            out["blocks"][b] = d
    return out
