"""Calibration targets: ArUco / ChArUco specs, their corners in the marker frame, detection, textures, PDFs.

The marker frame is OpenCV's, as its estimators return it:
- ``aruco``: origin at the marker's centre, x right, y up, z out of the face (towards the viewer); corners in
  OpenCV's order top-left, top-right, bottom-right, bottom-left at (-s/2, s/2), (s/2, s/2), (s/2, -s/2),
  (-s/2, -s/2) (``SOLVEPNP_IPPE_SQUARE``'s object points).
- ``charuco``: OpenCV's board frame (``CharucoBoard.getChessboardCorners``): origin at the board's top-left
  outer corner as printed, x along the squares_x row, y down the printed board, so z points into the board.
  Chessboard corner i (row-major, squares_x - 1 per row) is at ((i % (sx-1) + 1) * square, (i // (sx-1) + 1) *
  square, 0).
All of OpenCV's aruco/charuco API use lives here (OpenCV 5: ``ArucoDetector``, ``CharucoDetector``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError

KINDS = ("aruco", "charuco")


@dataclass(frozen=True)
class MarkerSpec:
    """session.json's ``marker``: one ArUco marker (``side_m``) or a ChArUco board (squares, sizes in m)."""

    kind: str
    dictionary: str
    id: int = 0
    side_m: float = 0.0
    squares_x: int = 0
    squares_y: int = 0
    square_m: float = 0.0
    marker_m: float = 0.0

    @classmethod
    def from_json(cls, data: object) -> "MarkerSpec":
        """Validate a ``marker`` object; ValueError naming the bad key."""
        if not isinstance(data, dict):
            raise ValueError("'marker' must be an object with 'kind' aruco or charuco")
        kind = data.get("kind")
        if kind not in KINDS:
            raise ValueError(f"marker 'kind' must be one of {KINDS}, got {kind!r}")
        name = data.get("dictionary")
        if not isinstance(name, str) or not hasattr(cv2.aruco, name) or not name.startswith("DICT_"):
            raise ValueError(f"marker 'dictionary' {name!r} is not an OpenCV predefined dictionary "
                             "(e.g. DICT_5X5_100)")

        def num(key, integer=False):
            v = data.get(key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) \
                    or (integer and v != int(v)):
                raise ValueError(f"marker '{key}' must be a {'whole ' if integer else ''}number, got {v!r}")
            return int(v) if integer else float(v)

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
        if self.kind == "aruco":
            return {"kind": "aruco", "dictionary": self.dictionary, "id": self.id, "side_m": self.side_m}
        return {"kind": "charuco", "dictionary": self.dictionary, "squares_x": self.squares_x,
                "squares_y": self.squares_y, "square_m": self.square_m, "marker_m": self.marker_m}

    @property
    def corner_count(self) -> int:
        return 4 if self.kind == "aruco" else (self.squares_x - 1) * (self.squares_y - 1)

    @property
    def min_corners(self) -> int:
        """Fewest corners a detection needs to count (PnP on a ChArUco board wants a few spread corners)."""
        return 4 if self.kind == "aruco" else 6

    def object_points(self) -> np.ndarray:
        """(corner_count, 3) corner positions in the marker frame (m); row i is corner id i."""
        if self.kind == "aruco":
            h = self.side_m / 2
            return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
        return np.asarray(charuco_board(self).getChessboardCorners(), dtype=float).reshape(-1, 3)

    def extent_m(self) -> tuple[float, float]:
        """Printed size (width, height) in m, without the white quiet zone."""
        if self.kind == "aruco":
            return self.side_m, self.side_m
        return self.squares_x * self.square_m, self.squares_y * self.square_m

    def describe(self) -> str:
        if self.kind == "aruco":
            return f"ArUco {self.dictionary} id {self.id}, {self.side_m * 1000:g} mm"
        return (f"ChArUco {self.squares_x}x{self.squares_y} {self.dictionary}, squares {self.square_m * 1000:g} mm, "
                f"markers {self.marker_m * 1000:g} mm")


def load_marker_spec(path: str | Path) -> MarkerSpec:
    """A spec from a JSON file (bare spec, or a session.json holding one under ``marker``)."""
    data = json.loads(Path(path).read_text())
    return MarkerSpec.from_json(data.get("marker", data))


def shipped_spec(kind: str) -> MarkerSpec:
    """The default target of each kind (calibration_data/markers)."""
    from importlib import resources

    name = {"aruco": "aruco_5x5_100_id7.json", "charuco": "charuco_5x7.json"}.get(kind)
    if name is None:
        raise ValueError(f"marker must be one of {KINDS}, got '{kind}'")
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


def marker_texture(spec: MarkerSpec, px_per_m: float, margin_m: float | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The printable target as an 8-bit grey image with a white quiet zone, and the 3x3 matrix mapping
    marker-plane points (x, y, 1) (m, marker frame, z = 0) to that image's pixels (OpenCV pixel centres)."""
    w_m, h_m = spec.extent_m()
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
