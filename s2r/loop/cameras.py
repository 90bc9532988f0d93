"""Camera sources for the loop and for ``s2r record``: recording playback and RealSense capture.

Every source exposes ``cameras`` (name -> :class:`transforms.rig.CameraModel`) and
``capture() -> MultiViewFrame`` (colour RGB uint8, depth uint16 registered to the
colour image, stamps in seconds). The synthetic source lives in
:mod:`s2r.loop.twin` because it shares the scene with the simulated robot.
"""

from __future__ import annotations

import os
import time
from typing import Protocol

import numpy as np

from s2r.core.errors import S2RError
from s2r.recording import CameraFrame, MultiViewFrame, RecordingReader
from transforms.rig import CameraModel, Rig


class EndOfStream(S2RError):
    """A finite camera source (a recording) has no more frames."""


class CameraSource(Protocol):
    """Anything that yields synchronised multi-view RGB-D frames."""

    cameras: dict[str, CameraModel]

    def capture(self) -> MultiViewFrame: ...

    def close(self) -> None: ...


class RecordingPlayback:
    """Plays a recording back frame by frame (streamed; bounded memory).

    ``capture()`` raises :class:`S2RError` once the recording is exhausted, unless
    ``loop=True``. With ``realtime=False`` (default) stamps are the recorded ones.
    """

    def __init__(self, path: str | os.PathLike, rig: Rig | None = None, loop: bool = False) -> None:
        self.reader = RecordingReader(path)
        self.cameras = self.reader.with_rig(rig) if rig is not None else {
            n: self.reader.cameras[n] for n in self.reader.camera_names
        }
        self.loop = loop
        self.index = 0

    def capture(self) -> MultiViewFrame:
        if self.index >= len(self.reader):
            if not self.loop:
                raise EndOfStream(f"{self.reader.path}: end of recording after {len(self.reader)} frames")
            self.index = 0
        frame = self.reader.frame(self.index)
        self.index += 1
        return frame

    def close(self) -> None:
        self.reader.close()


class RealSenseCameras:
    """Capture from RealSense D4xx cameras with pyrealsense2 (optional dependency).

    ``serials`` maps camera names to device serial numbers; depth is aligned to the
    colour stream so both share the colour intrinsics (SPEC section 4). Intrinsics
    come from the device (factory calibration); a rig, when given, supplies
    ``T_world_cam`` (and overrides intrinsics only if ``use_rig_intrinsics``).
    Stamps are the device timestamps in seconds (global time domain where available).
    """

    def __init__(
        self,
        serials: dict[str, str],
        width: int = 640,
        height: int = 480,
        fps: int = 30,
        rig: Rig | None = None,
        use_rig_intrinsics: bool = False,
    ) -> None:
        try:
            import pyrealsense2 as rs  # type: ignore[import-not-found]
        except ImportError:
            raise S2RError("RealSense capture needs pyrealsense2: pip install 's2r[realsense]'") from None
        self._rs = rs
        ctx = rs.context()
        present = {d.get_info(rs.camera_info.serial_number) for d in ctx.query_devices()}
        missing = {n: s for n, s in serials.items() if s not in present}
        if missing:
            raise S2RError(
                "RealSense: camera(s) not connected: "
                + ", ".join(f"{n} (serial {s})" for n, s in missing.items())
                + f"; connected serials: {', '.join(sorted(present)) or 'none'}"
            )
        self.pipelines = {}
        self.cameras = {}
        self.align = rs.align(rs.stream.color)
        for name, serial in serials.items():
            cfg = rs.config()
            cfg.enable_device(serial)
            cfg.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
            cfg.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
            pipe = rs.pipeline(ctx)
            profile = pipe.start(cfg)
            depth_scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
            intr = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
            K = np.array([[intr.fx, 0.0, intr.ppx], [0.0, intr.fy, intr.ppy], [0.0, 0.0, 1.0]])
            cam = CameraModel(name, intr.width, intr.height, K, np.asarray(intr.coeffs[:5], float), depth_scale)
            if rig is not None:
                rc = rig.camera(name)
                cam.T_world_cam = rc.T_world_cam
                if use_rig_intrinsics:
                    cam.K, cam.dist = rc.K.copy(), rc.dist.copy()
            self.pipelines[name] = pipe
            self.cameras[name] = cam
        self._n = 0

    def capture(self) -> MultiViewFrame:
        views = {}
        for name, pipe in self.pipelines.items():
            try:
                frames = self.align.process(pipe.wait_for_frames(1000))
            except RuntimeError as exc:
                raise S2RError(f"RealSense camera '{name}': no frames within 1 s ({exc}); check the USB 3 cable") from None
            color = np.asanyarray(frames.get_color_frame().get_data()).copy()
            depth = np.asanyarray(frames.get_depth_frame().get_data()).copy()
            views[name] = CameraFrame(color, depth, self.cameras[name].depth_scale, frames.get_timestamp() / 1e3)
        stamp = float(np.mean([v.stamp for v in views.values()]))
        frame = MultiViewFrame(self._n, stamp, views)
        self._n += 1
        return frame

    def close(self) -> None:
        for pipe in self.pipelines.values():
            try:
                pipe.stop()
            except RuntimeError:
                pass


def frame_age_s(frame: MultiViewFrame, now: float | None = None) -> float:
    """Age of a frame (s) relative to ``now`` (default ``time.time()``), from its oldest camera stamp."""
    now = time.time() if now is None else now
    return now - min(v.stamp for v in frame.views.values())
