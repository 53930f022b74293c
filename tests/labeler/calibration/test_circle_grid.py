"""The modified circle grid target (ros-industrial/industrial_calibration's): its spec, its points' numbering
and frame, its texture, and its detection on rendered images at known poses, turned images included (the
big circle fixes the numbering a symmetric grid leaves open); every wrong spec a user could give fails in one
line."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from armsight.cli.main import app
from armsight.labeler.calibration.handeye import pnp_pose
from armsight.labeler.calibration.synthetic import Scene, render_marker_image
from armsight.labeler.calibration.targets import MarkerDetector, MarkerSpec, marker_texture
from armsight.labeler.camera import CameraIntrinsics, project_points
from armsight.labeler.flange_poses import write_flange_poses
from armsight.labeler.transforms import make_transform, matrix_from_rotvec, pose_error, transform_points
from tests.conftest import assert_clean_failure

# the one centre (W-1)/2, (H-1)/2 makes a turned image the view of a camera turned about its axis
CAMERA = CameraIntrinsics(640, 480, 560.0, 560.0, 319.5, 239.5)
GRID = {"kind": "circle_grid", "rows": 10, "cols": 10, "spacing_m": 0.0254, "circle_m": 0.0127,
        "big_circle_m": 0.0254}
WIDE = dict(GRID, rows=4, cols=6, spacing_m=0.04, circle_m=0.02, big_circle_m=0.036)


def view(spec: MarkerSpec, tilt: tuple[float, float], spin: float, distance_m: float) -> np.ndarray:
    """``T_camera_marker``: the grid's centre ``distance_m`` ahead, its face towards the camera, tilted about
    two axes and spun about its normal (rad)."""
    R = matrix_from_rotvec([tilt[0], tilt[1], 0.0]) @ np.diag([1.0, -1.0, -1.0]) @ matrix_from_rotvec([0, 0, spin])
    centre = spec.object_points().mean(axis=0)
    return make_transform(R, np.array([0.012, -0.008, distance_m]) - R @ centre)


def render(spec: MarkerSpec, T_camera_marker: np.ndarray, seed: int = 0) -> np.ndarray:
    scene = Scene(None, CAMERA, spec, T_camera_marker, np.eye(4))
    image = render_marker_image(scene, np.eye(4), background=90, noise_grey=2.0, rng=np.random.default_rng(seed))
    return cv2.GaussianBlur(image, (0, 0), 0.7)


def turned(uv: np.ndarray, quarter_turns: int) -> np.ndarray:
    """Pixel positions after ``np.rot90(image, quarter_turns)`` (anticlockwise on screen) of a W x H image."""
    u, v = uv[:, 0], uv[:, 1]
    W, H = CAMERA.width, CAMERA.height
    return {1: np.column_stack([v, W - 1 - u]), 2: np.column_stack([W - 1 - u, H - 1 - v]),
            3: np.column_stack([H - 1 - v, u])}[quarter_turns]


def test_the_spec_numbers_its_points_as_industrial_calibration_does():
    spec = MarkerSpec.from_json(GRID)
    assert MarkerSpec.from_json(json.loads(json.dumps(spec.to_json()))) == spec
    pts, s = spec.object_points(), 0.0254
    assert pts.shape == (100, 3) and spec.corner_count == spec.min_corners == 100
    # ModifiedCircleGridTarget::createPoints: row-major, the first row at y = (rows - 1) * spacing; the big
    # circle, point (rows - 1) * cols, at the origin
    for i, xy in {0: (0, 9 * s), 9: (9 * s, 9 * s), 90: (0, 0), 99: (9 * s, 0), 23: (3 * s, 7 * s)}.items():
        assert np.allclose(pts[i], [*xy, 0.0]), i
    wide = MarkerSpec.from_json(WIDE)
    assert np.allclose(wide.object_points()[[0, 5, 18, 23]], [[0, 0.12, 0], [0.2, 0.12, 0], [0, 0, 0], [0.2, 0, 0]])
    assert "circle grid 10x10" in spec.describe() and spec.identity_keys == "rows, cols"


@pytest.mark.parametrize("edit, words", [
    ({"rows": 2}, "'rows' and 'cols' must be >= 3"),
    ({"cols": 4.5}, "'cols' must be a whole number"),
    ({"spacing_m": None}, "'spacing_m' must be a number"),
    ({"circle_m": 0.03}, "0 < circle_m < spacing_m"),
    ({"big_circle_m": 0.0127}, "circle_m < big_circle_m"),
    ({"big_circle_m": 0.03}, "big_circle_m <= 2 * (spacing_m - circle_m)"),
])
def test_a_bad_circle_grid_spec_names_its_key(edit, words):
    with pytest.raises(ValueError, match=words.replace("*", r"\*").replace("(", r"\(").replace(")", r"\)")):
        MarkerSpec.from_json(dict(GRID, **edit))


def test_the_texture_draws_each_circle_where_its_point_maps():
    spec = MarkerSpec.from_json(GRID)
    image, to_px = marker_texture(spec, px_per_m=2000.0)
    dark = 255.0 - image.astype(float)
    uv = (to_px @ np.column_stack([spec.object_points()[:, :2], np.ones(100)]).T).T[:, :2]
    areas = []
    for i, (u, v) in enumerate(uv):
        # the darkness within a disc holding this circle whole and nothing of its neighbours
        half = int((0.74 if i == 90 else 0.45) * spec.spacing_m * 2000)
        yy, xx = np.mgrid[-half:half + 1, -half:half + 1]
        r0, c0 = int(round(v)), int(round(u))
        win = dark[r0 - half:r0 + half + 1, c0 - half:c0 + half + 1] * (np.hypot(xx, yy) <= half)
        centroid = np.array([(win * (xx + c0)).sum(), (win * (yy + r0)).sum()]) / win.sum()
        assert np.all(np.abs(centroid - [u, v]) < 0.01), i
        areas.append(win.sum() / 255.0)
    small = np.median(areas)
    assert abs(small - np.pi * (spec.circle_m * 2000) ** 2 / 4) < 0.01 * small
    assert abs(areas[90] / small - 4.0) < 0.05                                         # the big circle, twice across
    # a quiet zone of one spacing around the circles' box
    q = int(spec.spacing_m * 2000) - 1
    assert image[:q].min() == 255 and image[-q:].min() == 255 and image[:, :q].min() == 255 \
        and image[:, -q:].min() == 255


@pytest.mark.parametrize("tilt, spin, distance", [((0.35, -0.2), 0.4, 0.6), ((-0.5, 0.3), 2.6, 0.8),
                                                  ((0.1, 0.55), -1.9, 0.7)])
def test_detection_recovers_a_known_pose(tilt, spin, distance):
    spec = MarkerSpec.from_json(GRID)
    T = view(spec, tilt, spin, distance)
    det = MarkerDetector(spec).detect(render(spec, T))
    assert det.reason is None
    truth = project_points(CAMERA, transform_points(T, spec.object_points()))
    assert np.array_equal(det.ids, np.arange(100))
    assert np.max(np.linalg.norm(det.uv_px - truth, axis=1)) < 0.2
    dt, dr = pose_error(pnp_pose(spec, det.ids, det.uv_px, CAMERA), T)
    assert dt < 0.5e-3 and np.degrees(dr) < 0.05


@pytest.mark.parametrize("grid", [GRID, WIDE], ids=["10x10", "4x6"])
def test_a_turned_image_keeps_the_numbering(grid):
    spec = MarkerSpec.from_json(grid)
    image = render(spec, view(spec, (0.3, -0.25), 0.7, 0.75 if grid is GRID else 0.9))
    detector = MarkerDetector(spec)
    det = detector.detect(image)
    assert det.reason is None
    for k in (1, 2, 3):
        other = detector.detect(np.ascontiguousarray(np.rot90(image, k)))
        assert other.reason is None, k
        # every id at the turned position of the same circle: the big circle is the origin either way
        assert np.max(np.linalg.norm(other.uv_px - turned(det.uv_px, k), axis=1)) < 0.05, k


def test_a_wrong_rows_or_cols_is_refused_with_the_reason():
    spec = MarkerSpec.from_json(GRID)
    image = render(spec, view(spec, (0.2, 0.1), 0.3, 0.7))
    for rows, cols in ((11, 10), (10, 12)):
        det = MarkerDetector(MarkerSpec.from_json(dict(GRID, rows=rows, cols=cols))).detect(image)
        assert det.reason.startswith(f"circle grid not found (saw 100 circles; a {rows}x{cols} grid has")
    # OpenCV finds a smaller grid inside the printed one: the circles beyond its sides give it away
    for rows, cols in ((8, 10), (10, 9), (5, 5)):
        det = MarkerDetector(MarkerSpec.from_json(dict(GRID, rows=rows, cols=cols))).detect(image)
        assert det.reason == f"circle grid not found (saw a grid larger than {rows}x{cols}: rows or cols too small)"
    # 4 rows of 6 given as 6 rows of 4: found, but the big circle sits where no such grid has its origin
    wide = MarkerSpec.from_json(WIDE)
    swapped = MarkerDetector(MarkerSpec.from_json(dict(WIDE, rows=6, cols=4)))
    det = swapped.detect(render(wide, view(wide, (0.2, 0.1), 0.3, 0.9)))
    assert det.reason is not None and "rows and cols swapped?" in det.reason
    blank = MarkerDetector(spec).detect(np.full((480, 640), 128, np.uint8))
    assert blank.reason == "circle grid not found (saw 0 circles; a 10x10 grid has 100)"


def test_a_capture_whose_grid_is_never_found_fails_in_one_line(tmp_path):
    spec = MarkerSpec.from_json(GRID)
    capture = tmp_path / "capture"
    (capture / "rgb").mkdir(parents=True)
    for k, spin in enumerate((0.3, 1.2, 2.0)):
        cv2.imwrite(str(capture / "rgb" / f"{k:06d}.png"), render(spec, view(spec, (0.2, -0.1), spin, 0.7), k))
    write_flange_poses(capture / "poses.csv", {k: make_transform(np.eye(3), [0.1 * k, 0, 0.5]) for k in range(3)})
    meta = {"camera": CAMERA.to_json(), "marker": dict(GRID, rows=9)}    # the printed grid has 10 rows
    (capture / "session.json").write_text(json.dumps(meta))
    out = tmp_path / "calibration.json"
    line = assert_clean_failure(CliRunner().invoke(app, ["calibrate", str(capture), "--out", str(out)]), out,
                                str(capture), "only 0 usable frames", "circle grid not found: 3",
                                "check session.json's marker (rows, cols)")
    assert "\n" not in line


def test_make_target_prints_a_circle_grid(tmp_path):
    spec_file = tmp_path / "grid.json"
    spec_file.write_text(json.dumps(GRID))
    out = tmp_path / "grid.pdf"
    result = CliRunner().invoke(app, ["make-target", "--marker", str(spec_file), "--out", str(out), "--paper", "a3"])
    assert result.exit_code == 0, result.output
    assert out.read_bytes().startswith(b"%PDF") and json.loads(out.with_suffix(".json").read_text()) == GRID
    small = tmp_path / "small.pdf"
    assert_clean_failure(CliRunner().invoke(app, ["make-target", "--marker", str(spec_file), "--out", str(small)]),
                         small, "does not fit on a4")
