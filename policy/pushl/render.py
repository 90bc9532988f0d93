"""Drawing Push-L states and writing them to video (OpenCV, imported on use).

Image convention: +u points right and +v points **up** (pixel row = (512 - v) * s),
as on the table seen from above.
"""

from __future__ import annotations

import os
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from policy.pushl.task import STATE_DIM, WALLS
from transforms.blocks import BLOCK_NAMES, BLOCKS, PUSHER_RADIUS, TABLE_RGB, WORKSPACE_SIZE, outline_at


def _to_px(points: ArrayLike, size: int) -> NDArray[np.int32]:
    P = np.asarray(points, dtype=float).reshape(-1, 2)
    s = size / WORKSPACE_SIZE
    return np.stack([P[:, 0] * s, (WORKSPACE_SIZE - P[:, 1]) * s], axis=1).round().astype(np.int32)


def render_state(state: ArrayLike, size: int = 512, action: ArrayLike | None = None) -> NDArray[np.uint8]:
    """Render a state vector (8,) to an RGB uint8 image; see :meth:`PushLEnv.render`."""
    import cv2

    s = np.asarray(state, dtype=float).reshape(STATE_DIM)
    img = np.full((size, size, 3), TABLE_RGB, dtype=np.uint8)
    lw = max(1, size // 256)
    for a, b in WALLS:
        cv2.line(img, tuple(_to_px(a, size)[0]), tuple(_to_px(b, size)[0]), (90, 90, 90), 2 * lw)
    for name in BLOCK_NAMES:
        col = np.asarray(BLOCKS[name].color_rgb, dtype=float)
        light = tuple(int(c) for c in (0.45 * col + 0.55 * 255))
        cv2.fillPoly(img, [_to_px(outline_at(name, BLOCKS[name].goal), size)], light, cv2.LINE_AA)
    for j, name in enumerate(BLOCK_NAMES):
        poly = _to_px(outline_at(name, s[3 * j : 3 * j + 3]), size)
        cv2.fillPoly(img, [poly], BLOCKS[name].color_rgb, cv2.LINE_AA)
        cv2.polylines(img, [poly], True, (40, 40, 40), lw, cv2.LINE_AA)
    c = _to_px(s[6:8], size)[0]
    r = int(round(PUSHER_RADIUS * size / WORKSPACE_SIZE))
    cv2.circle(img, (int(c[0]), int(c[1])), r, (110, 110, 110), -1, cv2.LINE_AA)
    if action is not None:
        t = _to_px(action, size)[0]
        d = max(3, size // 100)
        cv2.line(img, (int(t[0]) - d, int(t[1])), (int(t[0]) + d, int(t[1])), (200, 30, 30), lw)
        cv2.line(img, (int(t[0]), int(t[1]) - d), (int(t[0]), int(t[1]) + d), (200, 30, 30), lw)
    return img


def write_video(frames: Sequence[NDArray[np.uint8]], path: str | os.PathLike, fps: float = 10.0) -> None:
    """Write RGB frames (H, W, 3) uint8 to an mp4 (OpenCV ``mp4v``), atomically."""
    import cv2

    from s2r.core.atomic import atomic_path
    from s2r.core.errors import S2RError

    if not frames:
        raise S2RError(f"no frames to write to {path}")
    h, w = frames[0].shape[:2]
    with atomic_path(path, suffix=".mp4") as tmp:
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (w, h))
        if not writer.isOpened():
            raise S2RError(f"OpenCV could not open a mp4v video writer for {path}")
        try:
            for f in frames:
                writer.write(cv2.cvtColor(np.ascontiguousarray(f), cv2.COLOR_RGB2BGR))
        finally:
            writer.release()
