"""Rerun recording (.rrd) of the perception pipeline over time (rerun-sdk 0.41).

Entities (world frame, metres, z up):

- ``world/cams/<cam>``: ``T_world_cam`` and a pinhole; ``.../image`` JPEG colour, ``.../depth``
- ``world/cloud``: the full fused cloud (cropped to the workspace, voxel-downsampled)
- ``world/blocks/<block>``: the block mesh at the estimated pose (static mesh, per-frame
  transform; cleared when lost), ``world/blocks/<block>/points`` the fused block points
- ``world/keypoints/<block>``: keypoints at half height; ``sim/keypoints/<block>`` in sim units
- ``quality/<block>/fitness|rmse_mm``: scalars

Timelines: ``frame`` (sequence) and ``stamp`` (seconds). The file is written to a
temporary name and renamed on :meth:`RerunLogger.close` (:func:`s2r.core.atomic.atomic_path`).
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from s2r.core.atomic import atomic_path
from transforms.blocks import BLOCK_HEIGHT_M, BLOCKS
from transforms.rig import Rig


class RerunLogger:
    """Log frames of the pipeline into an .rrd file.

    Args:
        path: target .rrd file.
        rig: cameras (static transforms and pinholes are logged once).
        cloud_voxel_m: voxel size of the logged full cloud; 0 disables the cloud.
        depth: also log depth images.
        jpeg_quality: colour image compression.
    """

    def __init__(self, path: str | os.PathLike, rig: Rig, cloud_voxel_m: float = 0.006, depth: bool = False,
                 jpeg_quality: int = 75) -> None:
        import rerun as rr

        self.rr = rr
        self.path = Path(path)
        self._stack = contextlib.ExitStack()
        self._closed = True  # until the set-up below is done, abort() only removes the temporary
        try:
            self._tmp = self._stack.enter_context(atomic_path(self.path, suffix=".rrd.tmp"))
            self.rec = rr.RecordingStream("s2r_estimate")
            self.rec.save(str(self._tmp))
            self._setup(rig, cloud_voxel_m, depth, jpeg_quality)
        except BaseException:
            self._closed = False
            self.abort()
            raise
        self._closed = False

    def _setup(self, rig: Rig, cloud_voxel_m: float, depth: bool, jpeg_quality: int) -> None:
        rr = self.rr
        from perception.cloud import CameraGeometry
        from perception.models import block_model

        self.rig = rig
        self.cloud_voxel_m = cloud_voxel_m
        self.depth = depth
        self.jpeg_quality = jpeg_quality
        self.geoms = {n: CameraGeometry.from_camera(c) for n, c in rig.cameras.items()}
        rec = self.rec
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for n, c in rig.cameras.items():
            T = np.asarray(c.T_world_cam)
            rec.log(f"world/cams/{n}", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), static=True)
            rec.log(f"world/cams/{n}", rr.Pinhole(image_from_camera=c.K, width=c.width, height=c.height,
                                                  camera_xyz=rr.ViewCoordinates.RDF), static=True)
        for b, spec in BLOCKS.items():
            m = block_model(b, rig.sim_mapping.scale)
            rec.log(f"world/blocks/{b}/mesh", rr.Mesh3D(vertex_positions=m.mesh_vertices, triangle_indices=m.mesh_faces,
                                                         albedo_factor=(*spec.color_rgb, 200)), static=True)

    def log_frame(self, index: int, stamp: float, frame: Any, estimates: Mapping[str, Any], estimator: Any = None) -> None:
        """Log one frame: images, fused cloud, block poses, keypoints, quality."""
        rr, rec = self.rr, self.rec
        from perception.cloud import fused_cloud
        from perception.estimator import frame_views

        rec.set_time("frame", sequence=int(index))
        if np.isfinite(stamp):
            rec.set_time("stamp", duration=float(stamp))
        views = frame_views(frame)
        for n, (color, depth) in views.items():
            rec.log(f"world/cams/{n}/image", rr.Image(color).compress(jpeg_quality=self.jpeg_quality))
            if self.depth:
                rec.log(f"world/cams/{n}/depth", rr.DepthImage(depth, meter=1.0 / self.geoms[n].depth_scale))
        if self.cloud_voxel_m > 0:
            P, C = fused_cloud(self.geoms, {n: d for n, (_, d) in views.items()}, {n: c for n, (c, _) in views.items()},
                               workspace=self.rig.workspace, voxel_m=self.cloud_voxel_m, stride=2)
            rec.log("world/cloud", rr.Points3D(P, colors=C, radii=0.0015))
        mp = self.rig.sim_mapping
        for b, e in estimates.items():
            if e.found:
                T = e.T_world_block
                rec.log(f"world/blocks/{b}", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
                rec.log(f"world/blocks/{b}/mesh", rr.Mesh3D.from_fields(albedo_factor=(*BLOCKS[b].color_rgb, 200)))
                kw = mp.sim_to_world_point(e.keypoints_sim, z=float(T[2, 3]) + BLOCK_HEIGHT_M / 2)
                rec.log(f"world/keypoints/{b}", rr.Points3D(kw, radii=0.003, colors=(255, 255, 0)))
                rec.log(f"sim/keypoints/{b}", rr.Points2D(e.keypoints_sim, radii=2.0, colors=BLOCKS[b].color_rgb))
            else:
                rec.log(f"world/blocks/{b}/mesh", rr.Mesh3D.from_fields(albedo_factor=(128, 128, 128, 60)))
                rec.log(f"world/keypoints/{b}", rr.Clear(recursive=False))
                rec.log(f"sim/keypoints/{b}", rr.Clear(recursive=False))
            if len(e.points):
                rec.log(f"world/block_points/{b}", rr.Points3D(e.points, radii=0.001, colors=BLOCKS[b].color_rgb))
            rec.log(f"quality/{b}/fitness", rr.Scalars(float(e.fitness)))
            if np.isfinite(e.rmse):
                rec.log(f"quality/{b}/rmse_mm", rr.Scalars(float(e.rmse) * 1e3))

    def close(self, note: str | None = None) -> Path:
        """Flush and rename the .rrd onto its target. ``note``: one text line logged last
        (e.g. that the run was stopped early), so a cut-short recording says so."""
        if self._closed:
            return self.path
        self._closed = True
        if note:
            with contextlib.suppress(Exception):
                self.rec.log("log/status", self.rr.TextLog(note, level="WARN"), static=True)
        self.rec.flush()
        self.rec.disconnect()
        self._stack.close()  # atomic rename
        return self.path

    def abort(self) -> None:
        """Drop the partial file."""
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(Exception):
            self.rec.disconnect()
        self._stack.__exit__(RuntimeError, RuntimeError("aborted"), None)  # drops the temporary file
