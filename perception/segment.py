"""Colour segmentation of the blocks in the image (HSV hue windows) and hue proposals.

Images are uint8 (H, W, 3) **RGB**. Hue is OpenCV's 0..180 scale.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import cv2
import numpy as np
from numpy.typing import NDArray

from perception.config import HueRange
from transforms.sim_mapping import wrap_angle


def to_hsv(color_rgb: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """RGB uint8 (H, W, 3) -> HSV uint8 (OpenCV: H 0..180, S and V 0..255)."""
    return cv2.cvtColor(np.ascontiguousarray(color_rgb), cv2.COLOR_RGB2HSV)


def hue_mask(hsv: NDArray[np.uint8], r: HueRange) -> NDArray[np.uint8]:
    """uint8 (H, W) mask (255 inside) of pixels in the hue range ``r``; wraps through 0."""
    s, v = int(round(r.s_min)), int(round(r.v_min))
    lo, hi = int(np.floor(r.h_lo)), int(np.ceil(r.h_hi))
    if lo <= hi:
        return cv2.inRange(hsv, (lo, s, v), (hi, 255, 255))
    a = cv2.inRange(hsv, (lo, s, v), (180, 255, 255))
    b = cv2.inRange(hsv, (0, s, v), (hi, 255, 255))
    return cv2.bitwise_or(a, b)


def segment_blocks(
    color_rgb: NDArray[np.uint8],
    ranges: Mapping[str, HueRange],
    erode_px: int = 1,
    roi: Mapping[str, tuple[int, int, int, int]] | None = None,
) -> dict[str, NDArray[np.bool_]]:
    """Per block boolean (H, W) mask of its colour in one image.

    Args:
        color_rgb: uint8 (H, W, 3) RGB.
        ranges: block -> hue range.
        erode_px: erode each mask by this many pixels (drops mixed / flying edge pixels).
        roi: optional block -> (x0, y0, x1, y1) pixel box; pixels outside are not tested.
    """
    hsv = to_hsv(color_rgb)
    kernel = np.ones((2 * erode_px + 1, 2 * erode_px + 1), np.uint8) if erode_px > 0 else None
    out: dict[str, NDArray[np.bool_]] = {}
    for name, r in ranges.items():
        if roi is not None and name in roi:
            x0, y0, x1, y1 = roi[name]
            m = np.zeros(hsv.shape[:2], np.uint8)
            if x1 > x0 and y1 > y0:
                m[y0:y1, x0:x1] = hue_mask(hsv[y0:y1, x0:x1], r)
        else:
            m = hue_mask(hsv, r)
        if kernel is not None:
            m = cv2.erode(m, kernel)
        out[name] = m > 0
    return out


def block_pixels(
    color_rgb: NDArray[np.uint8],
    ranges: Mapping[str, HueRange],
    erode_px: int = 1,
    rois: Mapping[str, tuple[int, int, int, int] | None] | None = None,
    stride: int = 1,
) -> dict[str, tuple[NDArray[np.intp], NDArray[np.intp]]]:
    """Pixel coordinates (rows, columns) of each block's colour in one image.

    Args:
        color_rgb: uint8 (H, W, 3) RGB.
        ranges: block -> hue range.
        erode_px: erode each mask by this many pixels (drops mixed / flying edge pixels).
        rois: block -> (x0, y0, x1, y1) pixel box to search (exclusive end) or None for the
            whole image. Only the box is converted to HSV, so tracking with small boxes
            is cheap. A block missing from ``rois`` is searched in the whole image.
        stride: return only every ``stride``-th row and column of the mask (after erosion).
    """
    kernel = np.ones((2 * erode_px + 1, 2 * erode_px + 1), np.uint8) if erode_px > 0 else None
    H, W = color_rgb.shape[:2]
    full_hsv = None
    out: dict[str, tuple[NDArray[np.intp], NDArray[np.intp]]] = {}
    for name, r in ranges.items():
        roi = rois.get(name) if rois is not None else None
        if roi is None:
            if full_hsv is None:
                full_hsv = to_hsv(color_rgb)
            hsv, x0, y0 = full_hsv, 0, 0
        else:
            x0, y0, x1, y1 = (int(v) for v in roi)
            x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
            if x1 <= x0 or y1 <= y0:
                out[name] = (np.zeros(0, np.intp), np.zeros(0, np.intp))
                continue
            hsv = to_hsv(color_rgb[y0:y1, x0:x1])
        m = hue_mask(hsv, r)
        if kernel is not None:
            m = cv2.erode(m, kernel)
        if stride > 1:
            m = m[::stride, ::stride]
        ys, xs = np.nonzero(m)
        out[name] = (ys * stride + y0, xs * stride + x0)
    return out


def propose_hue_range(
    hsv_pixels: NDArray[np.uint8], coverage: float = 0.98, margin: float = 3.0
) -> HueRange:
    """Hue window holding ``coverage`` of the given HSV pixels (K, 3), widened by ``margin``.

    Works on the circular hue axis: the window is centred on the circular mean. ``s_min``
    and ``v_min`` are set just below the pixels' 2nd percentile (not under 40 / 25).
    """
    h = hsv_pixels[:, 0].astype(float) * (2 * np.pi / 180.0)
    mean = np.arctan2(np.sin(h).mean(), np.cos(h).mean())
    dev = np.abs(wrap_angle(h - mean)) * (180.0 / (2 * np.pi))
    half = float(np.quantile(dev, coverage)) + margin
    c = mean * 180.0 / (2 * np.pi) % 180.0
    s_min = max(40.0, float(np.quantile(hsv_pixels[:, 1], 0.02)) * 0.8)
    v_min = max(25.0, float(np.quantile(hsv_pixels[:, 2], 0.02)) * 0.8)
    return HueRange(round((c - half) % 180.0, 1), round((c + half) % 180.0, 1), round(s_min), round(v_min))


def propose_colors(
    images_rgb: Sequence[NDArray[np.uint8]],
    seeds: Mapping[str, HueRange],
    coverage: float = 0.98,
    seed_widen: float = 12.0,
) -> dict[str, tuple[HueRange, int]]:
    """Propose hue ranges per block from images in which the blocks are visible.

    Pixels are first gathered with the seed range widened by ``seed_widen`` (hue) and
    relaxed saturation / value (the defaults from ``BLOCKS[name].color_rgb`` are good
    seeds), then the window is fitted to the gathered pixels with
    :func:`propose_hue_range`. Returns block -> (range, number of pixels used).
    """
    result: dict[str, tuple[HueRange, int]] = {}
    hsvs = [to_hsv(im) for im in images_rgb]
    for name, r in seeds.items():
        wide = HueRange((r.h_lo - seed_widen) % 180, (r.h_hi + seed_widen) % 180, 60.0, 30.0)
        pix = [hsv[hue_mask(hsv, wide) > 0] for hsv in hsvs]
        allpix = np.concatenate(pix) if pix else np.zeros((0, 3), np.uint8)
        if len(allpix) < 50:
            result[name] = (r, int(len(allpix)))
            continue
        result[name] = (propose_hue_range(allpix, coverage), int(len(allpix)))
    return result
