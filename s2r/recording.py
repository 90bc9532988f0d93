"""Recording files (SPEC section 4): multi-camera RGB-D frames in HDF5.

Layout::

    /                      attrs: format = "s2r.recording", version = 1 (+ any extra attrs)
    /cameras/<name>/       attrs: width, height, K (3x3), dist (5,), depth_scale,
                           T_world_cam (4x4, optional)
    /cameras/<name>/color  uint8  (N, H, W, 3) RGB
    /cameras/<name>/depth  uint16 (N, H, W), 0 = no measurement, z-depth in depth units
    /cameras/<name>/stamp  float64 (N,) seconds
    /truth/blocks/<block>  float64 (N, 4, 4) T_world_block   (optional)
    /truth/pusher          float64 (N, 3) pusher tip in world (optional)

:class:`RecordingWriter` appends one multi-view frame at a time into chunked,
resizable datasets (one chunk per camera image, so files can be long and a
reader touches only the frame it needs). It writes to a temporary file beside
the target and renames it on a successful ``close()`` (``s2r.core.atomic``).

:class:`RecordingReader` validates the whole layout when it opens (errors name
the file, the group / dataset / attribute and what was expected), accepts
groups and attributes it does not know, exposes cameras as
:class:`transforms.rig.CameraModel` and streams frames: iterating reads frame
``i`` of every camera only, so memory stays bounded by one multi-view frame.
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from s2r.core.atomic import AtomicH5Writer
from s2r.core.errors import ConfigError
from transforms.rig import CameraModel, Rig
from transforms.rigid import rigid_problem, rigid_reason

RECORDING_FORMAT = "s2r.recording"
RECORDING_VERSION = 1


# ---------------------------------------------------------------------------------------
# Frames
@dataclass
class CameraFrame:
    """One camera's image pair at one frame.

    Attributes:
        color: uint8 (H, W, 3), RGB.
        depth: uint16 (H, W), z-depth in depth units; 0 = no measurement.
        depth_scale: metres per depth unit.
        stamp: seconds.
    """

    color: NDArray[np.uint8]
    depth: NDArray[np.uint16]
    depth_scale: float
    stamp: float

    def depth_m(self) -> NDArray[np.float32]:
        """Depth in metres (float32, NaN where there is no measurement)."""
        d = self.depth.astype(np.float32) * np.float32(self.depth_scale)
        d[self.depth == 0] = np.nan
        return d


@dataclass
class FrameTruth:
    """Ground truth at one frame (synthetic recordings): ``blocks[name]`` = T_world_block
    (4x4, metres), ``pusher`` = pusher tip in world (3,) or None."""

    blocks: dict[str, NDArray[np.float64]] = field(default_factory=dict)
    pusher: NDArray[np.float64] | None = None


@dataclass
class MultiViewFrame:
    """Frame ``index`` of all cameras. ``stamp`` is the mean of the camera stamps (s)."""

    index: int
    stamp: float
    views: dict[str, CameraFrame]
    truth: FrameTruth | None = None

    @property
    def color(self) -> dict[str, NDArray[np.uint8]]:
        return {n: v.color for n, v in self.views.items()}

    @property
    def depth(self) -> dict[str, NDArray[np.uint16]]:
        return {n: v.depth for n, v in self.views.items()}

    def __getitem__(self, camera: str) -> CameraFrame:
        return self.views[camera]


#: Alias: a "frame" of a recording is a multi-view frame.
Frame = MultiViewFrame


# ---------------------------------------------------------------------------------------
# Writer
class RecordingWriter(AtomicH5Writer):
    """Append multi-view RGB-D frames to a recording file.

    Usage::

        with RecordingWriter(path, cameras) as w:
            for ...:
                w.append(color={"cam0": rgb, ...}, depth={"cam0": d16, ...}, stamp=t,
                         truth_blocks={"L0": T, "L1": T}, truth_pusher=p)

    The file appears at ``path`` only when the writer closes without an error
    (a ``with`` block that raises leaves no file behind; so does :meth:`abort`).

    Args:
        path: target file.
        cameras: camera models (name, width, height, K, dist, depth_scale and,
            optionally, T_world_cam written as attributes).
        attrs: extra root attributes (e.g. ``source``, ``seed``).
        compression: HDF5 filter for the images: ``"gzip"`` (portable, default),
            ``"lzf"`` (faster, h5py only) or ``None``.
        compression_level: gzip level (1 = fastest).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        cameras: Mapping[str, CameraModel] | Sequence[CameraModel],
        attrs: Mapping[str, Any] | None = None,
        compression: str | None = "gzip",
        compression_level: int = 1,
    ) -> None:
        cams = list(cameras.values()) if isinstance(cameras, Mapping) else list(cameras)
        if not cams:
            raise ConfigError(f"{path}: a recording needs at least one camera")
        super().__init__(path)
        self.cameras: dict[str, CameraModel] = {c.name: c for c in cams}
        self._truth_blocks: list[str] | None = None
        self._truth_pusher: bool | None = None
        comp: dict[str, Any] = {}
        if compression == "gzip":
            comp = {"compression": "gzip", "compression_opts": int(compression_level)}
        elif compression is not None:
            comp = {"compression": compression}
        self._comp = comp
        f = self._f
        f.attrs["format"] = RECORDING_FORMAT
        f.attrs["version"] = RECORDING_VERSION
        for k, v in (attrs or {}).items():
            f.attrs[k] = v
        g = f.create_group("cameras")
        for c in cams:
            cg = g.create_group(c.name)
            cg.attrs["width"] = int(c.width)
            cg.attrs["height"] = int(c.height)
            cg.attrs["K"] = np.asarray(c.K, dtype=np.float64)
            cg.attrs["dist"] = np.asarray(c.dist, dtype=np.float64).reshape(5)
            cg.attrs["depth_scale"] = float(c.depth_scale)
            if c.T_world_cam is not None:
                cg.attrs["T_world_cam"] = np.asarray(c.T_world_cam, dtype=np.float64)
            H, W = int(c.height), int(c.width)
            cg.create_dataset("color", (0, H, W, 3), np.uint8, maxshape=(None, H, W, 3), chunks=(1, H, W, 3), **comp)
            cg.create_dataset("depth", (0, H, W), np.uint16, maxshape=(None, H, W), chunks=(1, H, W), **comp)
            cg.create_dataset("stamp", (0,), np.float64, maxshape=(None,), chunks=(1024,))

    @property
    def num_frames(self) -> int:
        return self._n

    # -- appending -----------------------------------------------------------------------
    def append(
        self,
        color: Mapping[str, ArrayLike],
        depth: Mapping[str, ArrayLike],
        stamp: float | Mapping[str, float],
        truth_blocks: Mapping[str, ArrayLike] | None = None,
        truth_pusher: ArrayLike | None = None,
    ) -> int:
        """Append one multi-view frame; returns its index.

        ``color[name]`` uint8 (H, W, 3) RGB and ``depth[name]`` uint16 (H, W) for every
        camera; ``stamp`` seconds (one for all cameras, or per camera). Truth is
        optional; the blocks / pusher present in the first frame fix which truth
        datasets exist (later frames that omit them store NaN).
        """
        if self._closed:
            raise ConfigError(f"{self.path}: recording writer is closed")
        for name, cam in self.cameras.items():
            if name not in color or name not in depth:
                raise ConfigError(f"{self.path}: frame {self._n} has no color/depth for camera '{name}'")
            c = np.asarray(color[name])
            d = np.asarray(depth[name])
            H, W = cam.height, cam.width
            if c.shape != (H, W, 3) or c.dtype != np.uint8:
                raise ConfigError(
                    f"{self.path}: camera '{name}' color must be uint8 {(H, W, 3)}, got {c.dtype} {c.shape}"
                )
            if d.shape != (H, W) or d.dtype != np.uint16:
                raise ConfigError(
                    f"{self.path}: camera '{name}' depth must be uint16 {(H, W)}, got {d.dtype} {d.shape}"
                )
        i = self._n
        g = self._f["cameras"]
        ts = {name: float(stamp[name]) if isinstance(stamp, Mapping) else float(stamp) for name in self.cameras}
        for name, t in ts.items():
            if not np.isfinite(t):
                raise ConfigError(f"{self.path}: camera '{name}' stamp of frame {i} is {t}; expected finite seconds")
        for name in self.cameras:
            cg = g[name]
            t = ts[name]
            for key, arr in (("color", color[name]), ("depth", depth[name])):
                ds = cg[key]
                ds.resize(i + 1, axis=0)
                ds[i] = np.asarray(arr)
            st = cg["stamp"]
            st.resize(i + 1, axis=0)
            st[i] = t
        self._append_truth(i, truth_blocks, truth_pusher)
        self._n = i + 1
        return i

    def _append_truth(self, i: int, blocks: Mapping[str, ArrayLike] | None, pusher: ArrayLike | None) -> None:
        f = self._f
        if self._truth_blocks is None:  # first frame decides the truth layout
            self._truth_blocks = sorted(blocks) if blocks else []
            self._truth_pusher = pusher is not None
            if self._truth_blocks:
                tb = f.require_group("truth/blocks")
                for b in self._truth_blocks:
                    tb.create_dataset(b, (0, 4, 4), np.float64, maxshape=(None, 4, 4), chunks=(256, 4, 4))
            if self._truth_pusher:
                f.require_group("truth").create_dataset(
                    "pusher", (0, 3), np.float64, maxshape=(None, 3), chunks=(1024, 3)
                )
        blocks = blocks or {}
        unknown = set(blocks) - set(self._truth_blocks)
        if unknown:
            raise ConfigError(
                f"{self.path}: frame {i} has truth for blocks {sorted(unknown)} not in the first frame "
                f"({self._truth_blocks})"
            )
        for b in self._truth_blocks:
            ds = f["truth/blocks"][b]
            ds.resize(i + 1, axis=0)
            ds[i] = np.asarray(blocks[b], dtype=np.float64).reshape(4, 4) if b in blocks else np.full((4, 4), np.nan)
        if self._truth_pusher:
            ds = f["truth/pusher"]
            ds.resize(i + 1, axis=0)
            ds[i] = np.asarray(pusher, dtype=np.float64).reshape(3) if pusher is not None else np.full(3, np.nan)

    def append_frame(self, frame: MultiViewFrame) -> int:
        """Append a :class:`MultiViewFrame` (e.g. copied from a reader)."""
        tb = frame.truth.blocks if frame.truth else None
        tp = frame.truth.pusher if frame.truth else None
        return self.append(
            {n: v.color for n, v in frame.views.items()},
            {n: v.depth for n, v in frame.views.items()},
            {n: v.stamp for n, v in frame.views.items()},
            tb,
            tp,
        )



# ---------------------------------------------------------------------------------------
# Reader
def _attr_str(v: Any) -> Any:
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    if isinstance(v, np.ndarray) and v.shape == () and v.dtype.kind in "SO":
        return _attr_str(v.item())
    return v


class RecordingReader:
    """Read a recording file, validated when opened.

    Attributes:
        path: the file.
        cameras: ``{name: CameraModel}`` from the camera attributes (``T_world_cam``
            None where the file has none; see :meth:`with_rig`).
        num_frames: N, the same for every camera.
        attrs: root attributes (format, version and any extras).

    Frames stream: ``reader[i]`` / ``for frame in reader`` read one multi-view frame
    at a time. Use as a context manager or call :meth:`close`.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        import h5py

        self.path = Path(path)
        if not self.path.is_file():
            raise ConfigError(f"recording {self.path} does not exist")
        if not h5py.is_hdf5(self.path):
            raise ConfigError(f"{self.path}: not an HDF5 file (expected an s2r recording, SPEC section 4)")
        try:
            self._f = h5py.File(self.path, "r")
        except OSError as exc:
            raise ConfigError(f"{self.path}: cannot open as HDF5 ({exc})") from None
        try:
            self._validate()
        except BaseException:
            self._f.close()
            raise

    # -- validation ------------------------------------------------------------------------
    def _err(self, where: str, msg: str) -> ConfigError:
        return ConfigError(f"{self.path}: {where}: {msg}")

    def _validate(self) -> None:
        import h5py

        f = self._f
        fmt = _attr_str(f.attrs.get("format"))
        if fmt != RECORDING_FORMAT:
            raise self._err("attribute '/.format'", f"is {fmt!r}, expected '{RECORDING_FORMAT}'")
        version = f.attrs.get("version")
        try:
            ok = int(version) == RECORDING_VERSION
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise self._err("attribute '/.version'", f"is {_attr_str(version)!r}, expected {RECORDING_VERSION}")
        self.attrs: dict[str, Any] = {k: _attr_str(v) for k, v in f.attrs.items()}
        g = f.get("cameras")
        if not isinstance(g, h5py.Group) or len(g) == 0:
            raise self._err("group '/cameras'", "missing or empty (expected one subgroup per camera)")
        self.cameras: dict[str, CameraModel] = {}
        n_by_cam: dict[str, int] = {}
        for name in g:
            cg = g[name]
            where = f"/cameras/{name}"
            if not isinstance(cg, h5py.Group):
                raise self._err(where, "expected a group")
            cam = self._camera_from_attrs(name, cg, where)
            H, W = cam.height, cam.width
            specs = (("color", np.uint8, (H, W, 3)), ("depth", np.uint16, (H, W)), ("stamp", None, ()))
            n = None
            for key, dtype, tail in specs:
                ds = cg.get(key)
                dwhere = f"dataset '{where}/{key}'"
                if not isinstance(ds, h5py.Dataset):
                    raise self._err(dwhere, "missing")
                if dtype is not None and ds.dtype != dtype:
                    raise self._err(dwhere, f"has dtype {ds.dtype}, expected {np.dtype(dtype).name}")
                if dtype is None and ds.dtype.kind != "f":
                    raise self._err(dwhere, f"has dtype {ds.dtype}, expected float64 seconds")
                if ds.ndim != 1 + len(tail) or tuple(ds.shape[1:]) != tail:
                    raise self._err(dwhere, f"has shape {ds.shape}, expected (N, {', '.join(map(str, tail))})"
                                    if tail else f"has shape {ds.shape}, expected (N,)")
                if n is None:
                    n = int(ds.shape[0])
                elif ds.shape[0] != n:
                    raise self._err(dwhere, f"has {ds.shape[0]} frames but '{where}/color' has {n}")
                if key == "stamp":
                    st = np.asarray(ds[()], dtype=np.float64)
                    bad = np.flatnonzero(~np.isfinite(st))
                    if bad.size:
                        raise self._err(dwhere, f"holds NaN or inf stamps ({bad.size}, first at frame {int(bad[0])}); "
                                        "expected finite seconds")
            self.cameras[name] = cam
            n_by_cam[name] = int(n or 0)
        counts = set(n_by_cam.values())
        if len(counts) > 1:
            detail = ", ".join(f"{k}: {v}" for k, v in n_by_cam.items())
            raise self._err("group '/cameras'", f"cameras have different frame counts ({detail}); expected the same N")
        self.num_frames = counts.pop()
        # truth (optional)
        self._truth_blocks: dict[str, Any] = {}
        self._truth_pusher = None
        tb = f.get("truth/blocks")
        if isinstance(tb, h5py.Group):
            for b in tb:
                ds = tb[b]
                self._check_truth(ds, f"/truth/blocks/{b}", (4, 4))
                self._truth_blocks[b] = ds
        tp = f.get("truth/pusher")
        if tp is not None:
            self._check_truth(tp, "/truth/pusher", (3,))
            self._truth_pusher = tp

    def _check_truth(self, ds: Any, where: str, tail: tuple[int, ...]) -> None:
        import h5py

        dwhere = f"dataset '{where}'"
        if not isinstance(ds, h5py.Dataset):
            raise self._err(dwhere, "expected a dataset")
        if ds.dtype.kind != "f":
            raise self._err(dwhere, f"has dtype {ds.dtype}, expected float64")
        want = (self.num_frames,) + tail
        if tuple(ds.shape) != want:
            raise self._err(dwhere, f"has shape {ds.shape}, expected {want} (N = {self.num_frames} camera frames)")

    def _camera_from_attrs(self, name: str, cg: Any, where: str) -> CameraModel:
        a = cg.attrs
        for key in ("width", "height", "K", "dist", "depth_scale"):
            if key not in a:
                raise self._err(f"attribute '{where}.{key}'", "missing")
        try:
            W, H = int(a["width"]), int(a["height"])
        except (TypeError, ValueError):
            raise self._err(f"attributes '{where}.width/height'", "expected integers") from None
        if W <= 0 or H <= 0:
            raise self._err(f"attributes '{where}.width/height'", f"must be positive, got {W} x {H}")
        K = np.asarray(a["K"], dtype=np.float64)
        if K.shape != (3, 3):
            raise self._err(f"attribute '{where}.K'", f"has shape {K.shape}, expected (3, 3)")
        if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
            raise self._err(f"attribute '{where}.K'", f"expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
        dist = np.asarray(a["dist"], dtype=np.float64).reshape(-1)
        if dist.shape != (5,):
            raise self._err(f"attribute '{where}.dist'", f"has {dist.size} values, expected 5 (k1 k2 p1 p2 k3)")
        ds = float(np.asarray(a["depth_scale"]).reshape(-1)[0])
        if not (np.isfinite(ds) and ds > 0):
            raise self._err(f"attribute '{where}.depth_scale'", f"is {ds}, expected positive metres per unit")
        T = None
        if "T_world_cam" in a:
            T = np.asarray(a["T_world_cam"], dtype=np.float64)
            if T.shape != (4, 4):
                raise self._err(f"attribute '{where}.T_world_cam'", f"has shape {T.shape}, expected (4, 4)")
            problem = rigid_problem(T, tol=1e-5)
            if problem is not None:
                raise self._err(f"attribute '{where}.T_world_cam'", f"not a rigid transform: {rigid_reason(problem)}")
        return CameraModel(name, W, H, K, dist, ds, T)

    # -- access ------------------------------------------------------------------------------
    def __enter__(self) -> "RecordingReader":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._f.close()

    def __len__(self) -> int:
        return self.num_frames

    @property
    def camera_names(self) -> list[str]:
        return list(self.cameras)

    def with_rig(self, rig: Rig) -> dict[str, CameraModel]:
        """Cameras with the rig's models taking precedence (SPEC 4: a rig given on the
        command line wins over the file's ``T_world_cam``). Every camera of the
        recording must be in the rig."""
        out = {}
        for name in self.cameras:
            if name not in rig.cameras:
                raise ConfigError(
                    f"{self.path}: camera '{name}' is not in rig {rig.source} (rig cameras: {', '.join(rig.cameras)})"
                )
            out[name] = rig.cameras[name]
        return out

    def stamps(self, camera: str | None = None) -> NDArray[np.float64]:
        """(N,) stamps of one camera (default: the first)."""
        name = camera or self.camera_names[0]
        self._need_camera(name)
        return np.asarray(self._f["cameras"][name]["stamp"][()], dtype=np.float64)

    def _need_camera(self, name: str) -> None:
        if name not in self.cameras:
            raise ConfigError(f"{self.path}: no camera '{name}' (cameras: {', '.join(self.cameras)})")

    @property
    def has_truth(self) -> bool:
        return bool(self._truth_blocks) or self._truth_pusher is not None

    @property
    def truth_block_names(self) -> list[str]:
        return list(self._truth_blocks)

    def truth_blocks(self) -> dict[str, NDArray[np.float64]]:
        """``{block: (N, 4, 4) T_world_block}`` (empty when the file has no truth)."""
        return {b: np.asarray(ds[()], dtype=np.float64) for b, ds in self._truth_blocks.items()}

    def truth_pusher(self) -> NDArray[np.float64] | None:
        """(N, 3) pusher tip in world, or None."""
        return None if self._truth_pusher is None else np.asarray(self._truth_pusher[()], dtype=np.float64)

    def frame(self, i: int, cameras: Iterable[str] | None = None) -> MultiViewFrame:
        """Read frame ``i`` (negative counts from the end) of the given cameras (default all)."""
        n = self.num_frames
        if not -n <= i < n:
            raise IndexError(f"{self.path}: frame {i} out of range (N = {n})")
        i = i % n
        names = list(cameras) if cameras is not None else self.camera_names
        g = self._f["cameras"]
        views = {}
        for name in names:
            self._need_camera(name)
            cg = g[name]
            views[name] = CameraFrame(
                color=cg["color"][i],
                depth=cg["depth"][i],
                depth_scale=self.cameras[name].depth_scale,
                stamp=float(cg["stamp"][i]),
            )
        truth = None
        if self.has_truth:
            truth = FrameTruth(
                blocks={b: np.asarray(ds[i], dtype=np.float64) for b, ds in self._truth_blocks.items()},
                pusher=None if self._truth_pusher is None else np.asarray(self._truth_pusher[i], dtype=np.float64),
            )
        stamp = float(np.mean([v.stamp for v in views.values()])) if views else float("nan")
        return MultiViewFrame(i, stamp, views, truth)

    def __getitem__(self, i: int) -> MultiViewFrame:
        return self.frame(i)

    def frames(
        self, start: int = 0, stop: int | None = None, step: int = 1, cameras: Iterable[str] | None = None
    ) -> Iterator[MultiViewFrame]:
        """Stream frames ``start:stop:step`` one at a time."""
        cams = list(cameras) if cameras is not None else None
        for i in range(*slice(start, stop, step).indices(self.num_frames)):
            yield self.frame(i, cams)

    def __iter__(self) -> Iterator[MultiViewFrame]:
        return self.frames()


def open_recording(path: str | os.PathLike) -> RecordingReader:
    """Open and validate a recording (same as ``RecordingReader(path)``)."""
    return RecordingReader(path)
