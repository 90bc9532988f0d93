"""Calibration targets: parse a board spec, build the OpenCV board, detect its corners.

Board frame (``board``): the OpenCV object frame of the target. Origin at the outer
corner of the first square (ChArUco) or at the first inner corner (chessboard), x along
the squares in x, y along the squares in y, z = x cross y, i.e. pointing *into* the
printed face (away from a viewer who sees the pattern). A board lying face-up on the
table therefore has its z axis pointing down, e.g. ``T_world_board = make_T(diag(1, -1, -1), t)``.

Specs (strings, case-insensitive prefix):

- ``charuco:SXxSY:SQUARE:MARKER:DICT[:legacy]`` — squares in x and y, square and marker
  side in metres, an ``cv2.aruco`` dictionary name (``DICT_5X5_100``); ``legacy`` selects
  the pattern of boards printed by older OpenCV (< 4.6) tools.
- ``chessboard:NXxNY:SQUARE`` — inner corners in x and y, square side in metres.

OpenCV 5 API only (``CharucoDetector.detectBoard`` / ``board.matchImagePoints``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from s2r.core.errors import ConfigError


@dataclass(frozen=True)
class BoardSpec:
    """A calibration target. ``kind`` is ``"charuco"`` or ``"chessboard"``; ``nx, ny`` are
    squares (ChArUco) or inner corners (chessboard); lengths in metres."""

    kind: str
    nx: int
    ny: int
    square_m: float
    marker_m: float = 0.0
    dictionary: str = "DICT_5X5_100"
    legacy: bool = False

    def __str__(self) -> str:
        if self.kind == "charuco":
            s = f"charuco:{self.nx}x{self.ny}:{self.square_m:g}:{self.marker_m:g}:{self.dictionary}"
            return s + (":legacy" if self.legacy else "")
        return f"chessboard:{self.nx}x{self.ny}:{self.square_m:g}"

    @property
    def n_corners(self) -> int:
        """Number of inner (chessboard) corners of the board."""
        return (self.nx - 1) * (self.ny - 1) if self.kind == "charuco" else self.nx * self.ny

    @property
    def size_m(self) -> tuple[float, float]:
        """Printed pattern size (x, y) in metres (chessboard: the squares around the inner corners)."""
        if self.kind == "charuco":
            return self.nx * self.square_m, self.ny * self.square_m
        return (self.nx + 1) * self.square_m, (self.ny + 1) * self.square_m

    @property
    def origin_offset_m(self) -> tuple[float, float]:
        """Position of the pattern's outer top-left corner in the board frame (metres)."""
        return (0.0, 0.0) if self.kind == "charuco" else (-self.square_m, -self.square_m)

    def object_points(self) -> NDArray[np.float64]:
        """All inner corners in the board frame, (n_corners, 3) metres, indexed by corner id."""
        if self.kind == "charuco":
            return np.asarray(make_charuco(self).getChessboardCorners(), dtype=np.float64).reshape(-1, 3)
        gx, gy = np.meshgrid(np.arange(self.nx), np.arange(self.ny))
        return np.column_stack([gx.ravel() * self.square_m, gy.ravel() * self.square_m, np.zeros(gx.size)])

    def outline(self) -> NDArray[np.float64]:
        """The four outer corners of the printed pattern in the board frame, (4, 3) metres."""
        ox, oy = self.origin_offset_m
        w, h = self.size_m
        return np.array([[ox, oy, 0], [ox + w, oy, 0], [ox + w, oy + h, 0], [ox, oy + h, 0]], dtype=float)


def parse_board_spec(spec: str) -> BoardSpec:
    """Parse ``charuco:7x5:0.04:0.03:DICT_5X5_100[:legacy]`` or ``chessboard:9x6:0.025``."""
    text = spec.strip()
    parts = text.split(":")
    kind = parts[0].lower()
    expected = (
        "expected 'charuco:SXxSY:SQUARE_M:MARKER_M:DICT[:legacy]' (e.g. charuco:7x5:0.04:0.03:DICT_5X5_100) "
        "or 'chessboard:NXxNY:SQUARE_M' (e.g. chessboard:9x6:0.025)"
    )

    def _size(s: str) -> tuple[int, int]:
        try:
            a, b = s.lower().split("x")
            return int(a), int(b)
        except ValueError:
            raise ConfigError(f"board spec '{spec}': size '{s}' is not NXxNY; {expected}") from None

    def _len(s: str, what: str) -> float:
        try:
            v = float(s)
        except ValueError:
            raise ConfigError(f"board spec '{spec}': {what} '{s}' is not a length in metres") from None
        if not (v > 0 and v < 10):
            raise ConfigError(f"board spec '{spec}': {what} must be a positive length in metres, got {v}")
        return v

    if kind == "charuco":
        if len(parts) not in (5, 6):
            raise ConfigError(f"board spec '{spec}': {expected}")
        nx, ny = _size(parts[1])
        if nx < 3 or ny < 3:
            raise ConfigError(f"board spec '{spec}': a ChArUco board needs at least 3 x 3 squares")
        square, marker = _len(parts[2], "square length"), _len(parts[3], "marker length")
        if marker >= square:
            raise ConfigError(f"board spec '{spec}': marker length {marker} must be smaller than square {square}")
        dname = parts[4].upper()
        if not dname.startswith("DICT_"):
            dname = "DICT_" + dname
        if not hasattr(cv2.aruco, dname):
            raise ConfigError(f"board spec '{spec}': unknown ArUco dictionary '{parts[4]}' (e.g. DICT_5X5_100)")
        legacy = False
        if len(parts) == 6:
            if parts[5].lower() != "legacy":
                raise ConfigError(f"board spec '{spec}': last field must be 'legacy', got '{parts[5]}'")
            legacy = True
        b = BoardSpec("charuco", nx, ny, square, marker, dname, legacy)
        n_markers = (nx * ny) // 2
        dict_size = int(dname.rsplit("_", 1)[-1]) if dname.rsplit("_", 1)[-1].isdigit() else 10**6
        if n_markers > dict_size:
            raise ConfigError(f"board spec '{spec}': {n_markers} markers do not fit dictionary {dname}")
        return b
    if kind == "chessboard":
        if len(parts) != 3:
            raise ConfigError(f"board spec '{spec}': {expected}")
        nx, ny = _size(parts[1])
        if nx < 3 or ny < 3:
            raise ConfigError(f"board spec '{spec}': a chessboard needs at least 3 x 3 inner corners")
        if nx == ny:
            raise ConfigError(
                f"board spec '{spec}': a square chessboard ({nx}x{ny}) is ambiguous by 90 degrees; "
                "use one with different inner-corner counts"
            )
        return BoardSpec("chessboard", nx, ny, _len(parts[2], "square length"))
    raise ConfigError(f"board spec '{spec}': unknown board kind '{parts[0]}'; {expected}")


def make_charuco(spec: BoardSpec) -> "cv2.aruco.CharucoBoard":
    """The ``cv2.aruco.CharucoBoard`` of a ChArUco spec."""
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, spec.dictionary))
    board = cv2.aruco.CharucoBoard((spec.nx, spec.ny), spec.square_m, spec.marker_m, d)
    if spec.legacy:
        board.setLegacyPattern(True)
    return board


def board_px_per_m(spec: BoardSpec, approx_px_per_m: float) -> float:
    """The texture resolution nearest ``approx_px_per_m`` with a whole number of pixels per square."""
    return max(4, int(round(spec.square_m * approx_px_per_m))) / spec.square_m


def board_image(spec: BoardSpec, px_per_m: float, margin_m: float = 0.0) -> NDArray[np.uint8]:
    """Greyscale image of the printed pattern, ``px_per_m`` pixels per metre, with a white
    margin of ``margin_m`` around it. Pixel (i, j) centre is at board-frame metres
    ``origin + ((j + 0.5) / px_per_m - margin_m, (i + 0.5) / px_per_m - margin_m)``."""
    sq_px = spec.square_m * px_per_m
    if abs(sq_px - round(sq_px)) > 1e-6:
        raise ValueError("board_image: px_per_m * square_m must be an integer (use board_px_per_m)")
    sq_px = int(round(sq_px))
    mpx = int(round(margin_m * px_per_m))
    nsx, nsy = (spec.nx, spec.ny) if spec.kind == "charuco" else (spec.nx + 1, spec.ny + 1)
    W, H = nsx * sq_px, nsy * sq_px
    if spec.kind == "charuco":
        img = make_charuco(spec).generateImage((W, H), marginSize=0, borderBits=1)
    else:
        sq = spec.square_m * px_per_m
        jj, ii = np.meshgrid(np.arange(W), np.arange(H))
        cx = np.floor((jj + 0.5) / sq).astype(int)
        cy = np.floor((ii + 0.5) / sq).astype(int)
        img = np.where((cx + cy) % 2 == 0, 0, 255).astype(np.uint8)
    return cv2.copyMakeBorder(img, mpx, mpx, mpx, mpx, cv2.BORDER_CONSTANT, value=255)


@dataclass
class Detection:
    """Board corners found in one image. ``ids`` index :meth:`BoardSpec.object_points`;
    ``image_points`` (n, 2) pixels (OpenCV convention: pixel centres at integers)."""

    ids: NDArray[np.int64]
    object_points: NDArray[np.float64]
    image_points: NDArray[np.float64]
    image_size: tuple[int, int]  # (width, height)
    source: str = ""
    markers_found: int = 0

    def __len__(self) -> int:
        return int(self.ids.size)


def _gray(image: NDArray, source: str) -> NDArray[np.uint8]:
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[:, :, :3]
    if img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)
    if img.ndim != 2:
        raise ConfigError(f"{source}: expected a greyscale or colour image, got shape {img.shape}")
    if img.dtype != np.uint8:
        if img.dtype == np.uint16:
            img = (img >> 8).astype(np.uint8)
        else:
            img = np.clip(img, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(img)


class BoardDetector:
    """Finds a board's corners in images (greyscale or colour, any size)."""

    def __init__(self, spec: BoardSpec) -> None:
        self.spec = spec
        self._obj = spec.object_points()
        if spec.kind == "charuco":
            self._board = make_charuco(spec)
            params = cv2.aruco.CharucoParameters()
            params.minMarkers = 1
            dparams = cv2.aruco.DetectorParameters()
            dparams.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE
            self._det = cv2.aruco.CharucoDetector(self._board, params, dparams)

    def detect(self, image: NDArray, source: str = "", min_corners: int = 6) -> Detection | None:
        """Detect corners; returns None when fewer than ``min_corners`` are found."""
        gray = _gray(image, source)
        h, w = gray.shape
        if self.spec.kind == "charuco":
            corners, ids, m_corners, m_ids = self._det.detectBoard(gray)
            n_markers = 0 if m_ids is None else int(len(m_ids))
            if corners is None or ids is None or len(ids) < min_corners:
                if n_markers > 0 and (corners is None or len(corners) == 0) and not self.spec.legacy:
                    # the classic silent failure: markers but no corners -> legacy pattern
                    alt = BoardDetector(BoardSpec(**{**self.spec.__dict__, "legacy": True}))
                    c2, i2, _, _ = alt._det.detectBoard(gray)
                    if i2 is not None and len(i2) >= min_corners:
                        raise ConfigError(
                            f"{source}: {n_markers} markers found but no ChArUco corners with board "
                            f"'{self.spec}'; the board uses the legacy pattern: add ':legacy' to the board spec"
                        )
                return None
            ids = ids.reshape(-1).astype(np.int64)
            img_pts = corners.reshape(-1, 2).astype(np.float64)
            return Detection(ids, self._obj[ids], img_pts, (w, h), source, n_markers)
        # chessboard: the sector-based detector is accurate and robust
        pattern = (self.spec.nx, self.spec.ny)
        ok, corners = cv2.findChessboardCornersSB(gray, pattern, flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
        if not ok or corners is None:
            ok, corners = cv2.findChessboardCorners(gray, pattern, flags=cv2.CALIB_CB_ADAPTIVE_THRESH)
            if not ok:
                return None
            crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 40, 0.001)
            corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), crit)
        img_pts = corners.reshape(-1, 2).astype(np.float64)
        ids = np.arange(self.spec.n_corners, dtype=np.int64)
        return Detection(ids, self._obj.copy(), img_pts, (w, h), source, 0)


def read_image(path: str) -> NDArray[np.uint8]:
    """Read an image file as RGB (or greyscale) uint8; raise ConfigError naming the file."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ConfigError(f"{path}: cannot read this image (missing, truncated or not an image file)")
    if img.ndim == 3 and img.shape[2] >= 3:
        img = cv2.cvtColor(img[:, :, :3], cv2.COLOR_BGR2RGB)
    return img
