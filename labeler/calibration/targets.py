"""Calibration targets: ArUco / ChArUco / circle-grid specs, their points in the marker frame, detection,
textures, PDFs.

The marker frame is OpenCV's, as its estimators return it:
- ``aruco``: origin at the marker's centre, x right, y up, z out of the face (towards the viewer); corners in
  OpenCV's order top-left, top-right, bottom-right, bottom-left at (-s/2, s/2), (s/2, s/2), (s/2, -s/2),
  (-s/2, -s/2) (``SOLVEPNP_IPPE_SQUARE``'s object points).
- ``charuco``: OpenCV's board frame (``CharucoBoard.getChessboardCorners``): origin at the board's top-left
  outer corner as printed, x along the squares_x row, y down the printed board, so z points into the board.
  Chessboard corner i (row-major, squares_x - 1 per row) is at ((i % (sx-1) + 1) * square, (i // (sx-1) + 1) *
  square, 0).
- ``circle_grid``: ros-industrial/industrial_calibration's modified circle grid: ``rows`` x ``cols`` dark
  circles ``spacing_m`` apart, the one at a corner bigger (``big_circle_m``). Origin at the big circle's
  centre, x along its row, y along its column, z out of the face; seen from the front with the big circle at
  the bottom left, x is right and y up. Point i (row-major, ``cols`` a row, the row farthest from the big
  circle first) is at ((i % cols) * spacing, (rows - 1 - i // cols) * spacing, 0), their
  ``ModifiedCircleGridTarget::createPoints``; the big circle is point (rows - 1) * cols.
All of OpenCV's aruco/charuco API use lives here (OpenCV 5: ``ArucoDetector``, ``CharucoDetector``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError

KINDS = ("aruco", "charuco", "circle_grid")


@dataclass(frozen=True)
class MarkerSpec:
    """session.json's ``marker``: one ArUco marker (``side_m``), a ChArUco board (squares, sizes in m) or a
    modified circle grid (rows, cols, spacing and circle diameters in m)."""

    kind: str
    dictionary: str
    id: int = 0
    side_m: float = 0.0
    squares_x: int = 0
    squares_y: int = 0
    square_m: float = 0.0
    marker_m: float = 0.0
    rows: int = 0
    cols: int = 0
    spacing_m: float = 0.0
    circle_m: float = 0.0
    big_circle_m: float = 0.0

    @classmethod
    def from_json(cls, data: object) -> "MarkerSpec":
        """Validate a ``marker`` object; ValueError naming the bad key."""
        if not isinstance(data, dict):
            raise ValueError("'marker' must be an object with 'kind' aruco or charuco")
        kind = data.get("kind")
        if kind not in KINDS:
            raise ValueError(f"marker 'kind' must be one of {KINDS}, got {kind!r}")

        def num(key, integer=False):
            v = data.get(key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) \
                    or (integer and v != int(v)):
                raise ValueError(f"marker '{key}' must be a {'whole ' if integer else ''}number, got {v!r}")
            return int(v) if integer else float(v)

        if kind == "circle_grid":
            return _circle_grid_spec(cls("circle_grid", "", rows=num("rows", True), cols=num("cols", True),
                                         spacing_m=num("spacing_m"), circle_m=num("circle_m"),
                                         big_circle_m=num("big_circle_m")))
        name = data.get("dictionary")
        if not isinstance(name, str) or not hasattr(cv2.aruco, name) or not name.startswith("DICT_"):
            raise ValueError(f"marker 'dictionary' {name!r} is not an OpenCV predefined dictionary "
                             "(e.g. DICT_5X5_100)")
        if kind == "aruco":
            spec = cls(kind, name, id=num("id", True), side_m=num("side_m"))
            if spec.side_m <= 0 or spec.id < 0:
                raise ValueError("marker 'side_m' must be > 0 and 'id' >= 0")
            if spec.id >= dictionary(name).bytesList.shape[0]:
                raise ValueError(f"marker id {spec.id} is not in {name}")
            return spec
        spec = cls(kind, name, squares_x=num("squares_x", True), squares_y=num("squares_y", True),
                   square_m=num("square_m"), marker_m=num("marker_m"))
        if spec.squares_x < 2 or spec.squares_y < 2:
            raise ValueError("charuco 'squares_x' and 'squares_y' must be >= 2")
        if not 0 < spec.marker_m < spec.square_m:
            raise ValueError("charuco needs 0 < marker_m < square_m")
        return spec

    def to_json(self) -> dict:
        if self.kind == "circle_grid":
            return {"kind": "circle_grid", "rows": self.rows, "cols": self.cols, "spacing_m": self.spacing_m,
                    "circle_m": self.circle_m, "big_circle_m": self.big_circle_m}
        if self.kind == "aruco":
            return {"kind": "aruco", "dictionary": self.dictionary, "id": self.id, "side_m": self.side_m}
        return {"kind": "charuco", "dictionary": self.dictionary, "squares_x": self.squares_x,
                "squares_y": self.squares_y, "square_m": self.square_m, "marker_m": self.marker_m}

    @property
    def corner_count(self) -> int:
        if self.kind == "circle_grid":
            return self.rows * self.cols
        return 4 if self.kind == "aruco" else (self.squares_x - 1) * (self.squares_y - 1)

    @property
    def min_corners(self) -> int:
        """Fewest corners a detection needs to count (PnP on a ChArUco board wants a few spread corners; a
        circle grid is found whole or not at all)."""
        if self.kind == "circle_grid":
            return self.corner_count
        return 4 if self.kind == "aruco" else 6

    @property
    def identity_keys(self) -> str:
        """The spec's keys a wrong-target failure points at (in the 'check session.json's marker' hint)."""
        return "rows, cols" if self.kind == "circle_grid" else "dictionary, id"

    def object_points(self) -> np.ndarray:
        """(corner_count, 3) corner (circle centre) positions in the marker frame (m); row i is corner id i."""
        if self.kind == "circle_grid":
            i = np.arange(self.corner_count)
            return np.column_stack([(i % self.cols) * self.spacing_m, (self.rows - 1 - i // self.cols) * self.spacing_m,
                                    np.zeros(len(i))])
        if self.kind == "aruco":
            h = self.side_m / 2
            return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
        return np.asarray(charuco_board(self).getChessboardCorners(), dtype=float).reshape(-1, 3)

    def extent_m(self) -> tuple[float, float]:
        """Printed size (width, height) in m, without the white quiet zone (a circle grid: its circles' box)."""
        if self.kind == "circle_grid":
            x0, x1, y0, y1 = self.circle_box_m()
            return x1 - x0, y1 - y0
        if self.kind == "aruco":
            return self.side_m, self.side_m
        return self.squares_x * self.square_m, self.squares_y * self.square_m

    def circle_box_m(self) -> tuple[float, float, float, float]:
        """A circle grid's bounding box in the marker frame: x min, x max, y min, y max (m)."""
        r, R = self.circle_m / 2, self.big_circle_m / 2
        return -R, (self.cols - 1) * self.spacing_m + r, -R, (self.rows - 1) * self.spacing_m + r

    def describe(self) -> str:
        if self.kind == "circle_grid":
            return (f"circle grid {self.rows}x{self.cols}, spacing {self.spacing_m * 1000:g} mm, circles "
                    f"{self.circle_m * 1000:g} mm, origin circle {self.big_circle_m * 1000:g} mm")
        if self.kind == "aruco":
            return f"ArUco {self.dictionary} id {self.id}, {self.side_m * 1000:g} mm"
        return (f"ChArUco {self.squares_x}x{self.squares_y} {self.dictionary}, squares {self.square_m * 1000:g} mm, "
                f"markers {self.marker_m * 1000:g} mm")


def _circle_grid_spec(spec: MarkerSpec) -> MarkerSpec:
    """A circle grid spec if its sizes make a target that can be printed and found; ValueError otherwise."""
    if spec.rows < 3 or spec.cols < 3:
        raise ValueError(f"circle_grid 'rows' and 'cols' must be >= 3, got {spec.rows} and {spec.cols}")
    if not 0 < spec.circle_m < spec.spacing_m:
        raise ValueError("circle_grid needs 0 < circle_m < spacing_m")
    # bigger, but clear of its neighbours by at least half a small circle
    if not spec.circle_m < spec.big_circle_m <= 2 * spec.spacing_m - 2 * spec.circle_m:
        raise ValueError("circle_grid needs circle_m < big_circle_m <= 2 * (spacing_m - circle_m)")
    return spec


def load_marker_spec(path: str | Path) -> MarkerSpec:
    """A spec from a JSON file (bare spec, or a session.json holding one under ``marker``)."""
    data = json.loads(Path(path).read_text())
    return MarkerSpec.from_json(data.get("marker", data))


def shipped_spec(kind: str) -> MarkerSpec:
    """The default target of each kind (calibration_data/markers)."""
    from importlib import resources

    shipped = {"aruco": "aruco_5x5_100_id7.json", "charuco": "charuco_5x7.json"}
    name = shipped.get(kind)
    if name is None:
        raise ValueError(f"marker must be one of {tuple(shipped)} (the shipped specs), got '{kind}'")
    folder = resources.files("armsight.calibration_data") / "markers"
    return MarkerSpec.from_json(json.loads((folder / name).read_text()))


def dictionary(name: str):
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def charuco_board(spec: MarkerSpec):
    return cv2.aruco.CharucoBoard((spec.squares_x, spec.squares_y), spec.square_m, spec.marker_m,
                                  dictionary(spec.dictionary))


@dataclass(frozen=True)
class Detection:
    """Corners found in one image: corner ids (rows of ``object_points``) and sub-pixel positions (px).

    ``reason`` is None for a usable detection, else why the frame cannot be used.
    """

    ids: np.ndarray          # (N,) int
    uv_px: np.ndarray        # (N, 2)
    reason: str | None = None
    other_ids: tuple[int, ...] = ()   # ArUco ids seen that the spec does not name (a wrong-id hint)


class MarkerDetector:
    """Detects one spec's corners with sub-pixel refinement (built once, reused per image)."""

    def __init__(self, spec: MarkerSpec):
        self.spec = spec
        if spec.kind == "circle_grid":
            self._blobs: dict[tuple[int, int], object] = {}     # blob detector by image size
            return
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        params.cornerRefinementWinSize = 4
        params.cornerRefinementMinAccuracy = 0.01
        if spec.kind == "aruco":
            self._aruco = cv2.aruco.ArucoDetector(dictionary(spec.dictionary), params)
        else:
            self._board = charuco_board(spec)
            self._charuco = cv2.aruco.CharucoDetector(self._board, cv2.aruco.CharucoParameters(), params)

    def detect(self, gray: np.ndarray) -> Detection:
        """Corners in an 8-bit grey (or RGB) image."""
        if gray.ndim == 3:
            gray = cv2.cvtColor(gray, cv2.COLOR_RGB2GRAY)
        empty = (np.zeros(0, int), np.zeros((0, 2)))
        if self.spec.kind == "circle_grid":
            if gray.shape not in self._blobs:
                self._blobs[gray.shape] = circle_blob_detector(gray.shape)
            return detect_circle_grid(gray, self.spec, self._blobs[gray.shape])
        if self.spec.kind == "aruco":
            corners, ids, _ = self._aruco.detectMarkers(gray)
            ids = np.asarray(ids).reshape(-1)
            hits = np.flatnonzero(ids == self.spec.id)
            others = tuple(sorted(int(i) for i in set(ids.tolist()) - {self.spec.id}))
            if hits.size == 0:
                why = ("marker not detected" if not others
                       else f"marker id {self.spec.id} not found (saw ids {list(others)})")
                return Detection(*empty, why, others)
            if hits.size > 1:
                return Detection(*empty, f"marker id {self.spec.id} seen {hits.size} times", others)
            uv = np.asarray(corners[hits[0]], dtype=float).reshape(4, 2)
            return Detection(np.arange(4), uv, None, others)
        cc, cids, _, mids = self._charuco.detectBoard(gray)
        if cids is None or len(cids) == 0:
            n = 0 if mids is None else len(mids)
            return Detection(*empty,
                             "board not detected" if n == 0 else f"board not detected ({n} markers, no corners)")
        cids = np.asarray(cids).reshape(-1).astype(int)
        uv = np.asarray(cc, dtype=float).reshape(-1, 2)
        if len(cids) < self.spec.min_corners:
            return Detection(cids, uv, f"only {len(cids)} ChArUco corners (need {self.spec.min_corners})")
        obj = self.spec.object_points()[cids]
        # corners on one line cannot give a pose
        spread = np.linalg.svd(obj[:, :2] - obj[:, :2].mean(0), compute_uv=False)
        if spread[1] < 0.5 * self.spec.square_m:
            return Detection(cids, uv, "ChArUco corners lie on one line")
        return Detection(cids, uv)


def circle_blob_detector(shape: tuple[int, ...]):
    """OpenCV's blob detector for a circle grid's dark circles in an image of this shape: thresholds 20 to 220
    every 10 (ros-industrial's settings), convex, from 12 px up to a 40th of the image (the big circle close)."""
    p = cv2.SimpleBlobDetector_Params()
    p.minThreshold, p.maxThreshold, p.thresholdStep = 20.0, 220.0, 10.0
    p.filterByColor, p.blobColor = True, 0
    p.filterByArea, p.minArea, p.maxArea = True, 12.0, float(shape[0] * shape[1]) / 40.0
    p.filterByCircularity = False
    p.filterByInertia, p.minInertiaRatio = True, 0.1      # circles seen at a slant are ellipses
    p.filterByConvexity, p.minConvexity = True, 0.9
    return cv2.SimpleBlobDetector_create(p)


def find_circle_grid(gray: np.ndarray, rows: int, cols: int, detector) -> np.ndarray | None:
    """(h, w, 2) circle centres (px) of a rows x cols symmetric grid in OpenCV's order (either way round:
    h, w is rows, cols or cols, rows), or None where OpenCV finds no such grid."""
    for size in [(cols, rows)] + ([(rows, cols)] if rows != cols else []):
        for flags in (cv2.CALIB_CB_SYMMETRIC_GRID, cv2.CALIB_CB_SYMMETRIC_GRID | cv2.CALIB_CB_CLUSTERING):
            found, centres = cv2.findCirclesGrid(gray, size, flags=flags, blobDetector=detector)
            if found and centres is not None and len(centres) == rows * cols:
                return np.asarray(centres, dtype=float).reshape(size[1], size[0], 2)
    return None


def grid_orientations(grid: np.ndarray, rows: int, cols: int) -> list[np.ndarray]:
    """The grid's index layouts a front view of the target can have: the (rows, cols) turns and transposes of
    ``grid`` (h, w, k; uv first) whose x (along the last row) and y (up the first column) turn clockwise in
    the image (y down), as x right and y up do. Each puts a different corner at [-1, 0], the origin."""
    out = []
    for g in (grid, grid.transpose(1, 0, 2)):
        for k in range(4):
            t = np.rot90(g, k)
            if t.shape[:2] != (rows, cols):
                continue
            dx, dy = t[-1, -1, :2] - t[-1, 0, :2], t[0, 0, :2] - t[-1, 0, :2]
            if dx[0] * dy[1] - dx[1] * dy[0] < 0:
                out.append(t)
    return out


def origin_size_ratio(sizes: np.ndarray) -> float:
    """How much bigger the circle at [-1, 0] of an oriented (rows, cols) size grid is than its two
    neighbours (mean of the two ratios, as ros-industrial's finder)."""
    return float((sizes[-1, 0] / sizes[-1, 1] + sizes[-1, 0] / sizes[-2, 0]) / 2)


def grid_continues(grid: np.ndarray, blobs_uv: np.ndarray) -> bool:
    """Whether a blob sits one step beyond most circles of some side of the (h, w, 2) grid: the printed grid
    is larger than the spec's rows x cols."""
    sides = [(grid[0], grid[1]), (grid[-1], grid[-2]), (grid[:, 0], grid[:, 1]), (grid[:, -1], grid[:, -2])]
    for edge, inner in sides:
        step = edge - inner
        beyond = edge + step
        d = np.linalg.norm(beyond[:, None, :] - blobs_uv[None, :, :], axis=2).min(axis=1)
        if np.mean(d < 0.3 * np.linalg.norm(step, axis=1)) > 0.5:
            return True
    return False


def detect_circle_grid(gray: np.ndarray, spec: MarkerSpec, detector=None) -> Detection:
    """A modified circle grid's centres in an 8-bit grey image, numbered as the spec's object points: OpenCV's
    ``findCirclesGrid`` (symmetric) with a blob detector, then the one front-view layout whose origin corner
    holds the biggest circle (which settles the turn a symmetric grid leaves open)."""
    empty = (np.zeros(0, int), np.zeros((0, 2)))
    detector = detector or circle_blob_detector(gray.shape)
    rows, cols = spec.rows, spec.cols
    keypoints = detector.detect(gray)
    blobs = np.array([k.pt for k in keypoints], dtype=float).reshape(-1, 2)
    grid = find_circle_grid(gray, rows, cols, detector)
    if grid is None:
        return Detection(*empty, f"circle grid not found (saw {len(blobs)} circles; a {rows}x{cols} grid has "
                                 f"{rows * cols})")
    if grid_continues(grid, blobs):
        return Detection(*empty, f"circle grid not found (saw a grid larger than {rows}x{cols}: rows or cols "
                                 "too small)")
    # each centre's blob diameter (findCirclesGrid returns the detector's own centres)
    dist = np.linalg.norm(grid.reshape(-1, 1, 2) - blobs[None], axis=2)
    if dist.min(axis=1).max() > 1.0:
        return Detection(*empty, "circle grid found but its circles could not be sized")
    sizes = np.array([k.size for k in keypoints])[dist.argmin(axis=1)].reshape(grid.shape[:2] + (1,))
    layouts = grid_orientations(np.concatenate([grid, sizes], axis=2), rows, cols)
    ratios = [origin_size_ratio(t[..., 2]) for t in layouts]
    need = 1 + 0.35 * (spec.big_circle_m / spec.circle_m - 1)
    best = int(np.argmax(ratios)) if ratios else -1
    others = [r for k, r in enumerate(ratios) if k != best]
    if best < 0 or ratios[best] < need or (others and max(others) > ratios[best] / 1.25):
        seen = ", ".join(f"{r:.2f}" for r in ratios)
        return Detection(*empty, f"circle grid found but not its big origin circle (corner circles {seen} times "
                                 f"their neighbours, need one >= {need:.2f}; rows and cols swapped?)")
    uv = np.ascontiguousarray(layouts[best][..., :2].reshape(-1, 2))
    return Detection(np.arange(rows * cols), uv)


def marker_texture(spec: MarkerSpec, px_per_m: float, margin_m: float | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The printable target as an 8-bit grey image with a white quiet zone, and the 3x3 matrix mapping
    marker-plane points (x, y, 1) (m, marker frame, z = 0) to that image's pixels (OpenCV pixel centres)."""
    w_m, h_m = spec.extent_m()
    if spec.kind == "circle_grid":
        return circle_grid_texture(spec, px_per_m, spec.spacing_m if margin_m is None else margin_m)
    if margin_m is None:
        margin_m = 0.25 * min(w_m, h_m) if spec.kind == "aruco" else 0.5 * spec.square_m
    margin = int(round(margin_m * px_per_m))
    w, h = int(round(w_m * px_per_m)), int(round(h_m * px_per_m))
    if spec.kind == "charuco":  # whole pixels per square: OpenCV's generateImage fails on some other sizes
        per_square = max(int(round(spec.square_m * px_per_m)), 1)
        w, h = spec.squares_x * per_square, spec.squares_y * per_square
    if spec.kind == "aruco":
        core = cv2.aruco.generateImageMarker(dictionary(spec.dictionary), spec.id, w, borderBits=1)
        # image column c covers x in [-s/2 + c/ppm, ...]; y is up in the marker frame, down in the image
        s = w / spec.side_m
        to_px = np.array([[s, 0.0, w / 2 - 0.5 + margin], [0.0, -s, h / 2 - 0.5 + margin], [0.0, 0.0, 1.0]])
    else:
        core = charuco_board(spec).generateImage((w, h), marginSize=0, borderBits=1)
        sx, sy = w / w_m, h / h_m
        to_px = np.array([[sx, 0.0, margin - 0.5], [0.0, sy, margin - 0.5], [0.0, 0.0, 1.0]])
    image = np.full((h + 2 * margin, w + 2 * margin), 255, np.uint8)
    image[margin:margin + h, margin:margin + w] = core
    return image, to_px


def circle_grid_texture(spec: MarkerSpec, px_per_m: float, margin_m: float) -> tuple[np.ndarray, np.ndarray]:
    """``marker_texture`` of a circle grid: each circle drawn by its exact pixel coverage (anti-aliased to the
    centre's true position), y up in the marker frame and down in the image."""
    x0, _, _, y1 = spec.circle_box_m()
    w_m, h_m = spec.extent_m()
    margin = int(round(margin_m * px_per_m))
    w, h = int(np.ceil(w_m * px_per_m)) + 2 * margin, int(np.ceil(h_m * px_per_m)) + 2 * margin
    to_px = np.array([[px_per_m, 0.0, margin - x0 * px_per_m - 0.5],
                      [0.0, -px_per_m, margin + y1 * px_per_m - 0.5], [0.0, 0.0, 1.0]])
    dark = np.zeros((h, w), np.float32)
    diameters = np.full(spec.corner_count, spec.circle_m)
    diameters[(spec.rows - 1) * spec.cols] = spec.big_circle_m
    for (x, y, _), d in zip(spec.object_points(), diameters):
        u, v = (to_px @ [x, y, 1.0])[:2]
        r = d / 2 * px_per_m
        c0, c1 = max(int(u - r) - 1, 0), min(int(u + r) + 3, w)
        r0, r1 = max(int(v - r) - 1, 0), min(int(v + r) + 3, h)
        yy, xx = np.mgrid[r0:r1, c0:c1]
        cover = np.clip(r + 0.5 - np.hypot(xx - u, yy - v), 0.0, 1.0)   # a pixel's area inside, to first order
        dark[r0:r1, c0:c1] = np.maximum(dark[r0:r1, c0:c1], cover)
    return np.round(255.0 * (1.0 - dark)).astype(np.uint8), to_px


PAPERS_MM = {"a4": (210.0, 297.0), "a3": (297.0, 420.0), "letter": (215.9, 279.4)}


def write_target_pdf(spec: MarkerSpec, path: str | Path, paper: str = "a4") -> Path:
    """A PDF of the target at true size on ``paper``, with its spec and a 50 mm check bar; also writes the
    spec as JSON beside it (``FILE.json``, ready for session.json's ``marker``). Both written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..dataset import atomic_file

    if paper not in PAPERS_MM:
        raise InputError(f"paper must be one of {sorted(PAPERS_MM)}, got '{paper}'")
    pw, ph = PAPERS_MM[paper]
    image, to_px = marker_texture(spec, px_per_m=20000.0 if spec.kind == "aruco" else 12000.0, margin_m=0.0)
    w_mm, h_mm = (e * 1000 for e in spec.extent_m())
    if w_mm > pw - 20 or h_mm > ph - 45:
        raise InputError(f"the target ({w_mm:.0f} x {h_mm:.0f} mm) does not fit on {paper} "
                         f"({pw:.0f} x {ph:.0f} mm) with margins; pick a larger paper or a smaller target")
    fig = plt.figure(figsize=(pw / 25.4, ph / 25.4))
    left, top = (pw - w_mm) / 2, 25.0
    ax = fig.add_axes([left / pw, 1 - (top + h_mm) / ph, w_mm / pw, h_mm / ph])
    # "none": embedded unresampled, placed exactly
    ax.imshow(image, cmap="gray", vmin=0, vmax=255, interpolation="none", aspect="auto")
    ax.set_axis_off()
    fig.text(0.5, 1 - 12 / ph, spec.describe(), ha="center", va="center", fontsize=10)
    fig.text(0.5, 1 - 18 / ph, "print at 100 % (no 'fit to page'); the bar below must measure 50 mm",
             ha="center", va="center", fontsize=7)
    bar_y = 1 - (top + h_mm + 12) / ph
    bar = fig.add_axes([(pw / 2 - 25) / pw, bar_y, 50 / pw, 1.5 / ph])
    bar.set_facecolor("black")
    bar.set_xticks([])
    bar.set_yticks([])
    fig.text(0.5, bar_y - 4 / ph, "50 mm", ha="center", va="center", fontsize=7)
    path = Path(path)
    with atomic_file(path) as tmp:
        fig.savefig(tmp, format="pdf")
    plt.close(fig)
    with atomic_file(path.with_suffix(".json")) as tmp:
        tmp.write_text(json.dumps(spec.to_json(), indent=2) + "\n")
    return path
