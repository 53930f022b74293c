"""Augmentation keeps the labels true: synthetic scenes with known projections, seeded."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from armsight.estimator.data.augment import (
    NO_PHOTOMETRIC,
    AugmentConfig,
    GeometricAugment,
    OccluderConfig,
    TrainingSample,
    apply_camera_warp,
    augment_sample,
    camera_warp,
    crop_warp,
    cutout_occluders,
    feather_alpha,
    photometric,
    random_background,
    replace_background,
    rotated_distortion,
    training_sample_of,
    warp_image,
)
from armsight.labeler.camera import CameraIntrinsics, in_image, preset, project_points

PINHOLE = CameraIntrinsics(640, 480, 615.0, 615.0, 320.0, 240.0)
ALL_ON = GeometricAugment(output_size=(320, 256), scale_range=(0.6, 1.6), scale_probability=1.0,
                          shift_fraction=0.15, shift_probability=1.0, rotation_range_deg=(-60.0, 60.0),
                          rotation_probability=1.0)
CROP_ON = GeometricAugment(output_size=(256, 256), rotation_range_deg=(-40.0, 40.0), rotation_probability=1.0,
                           crop_probability=1.0)
# a camera with every OpenCV term that rotates (tangential and thin prism), not only radial ones
TANGENTIAL = CameraIntrinsics(640, 480, 600.0, 580.0, 331.0, 236.0,
                              (0.1, -0.2, 0.004, -0.006, 0.05, 0.01, 0.02, 0.03, 0.003, -0.002, 0.001, 0.002))


def points_in_front(rng, camera: CameraIntrinsics, n: int = 40) -> np.ndarray:
    """(n, 3) camera-frame points whose undistorted projections fall on the image."""
    uv = rng.uniform((0, 0), (camera.width - 1, camera.height - 1), (n, 2))
    z = rng.uniform(0.8, 4.0, n)
    return np.column_stack([(uv[:, 0] - camera.cx) / camera.fx * z, (uv[:, 1] - camera.cy) / camera.fy * z, z])


def scene(rng, camera: CameraIntrinsics, n: int = 40) -> TrainingSample:
    pts = points_in_front(rng, camera, n)
    uv = project_points(camera, pts)
    image = rng.integers(0, 256, (camera.height, camera.width, 3), dtype=np.uint8)
    mask = np.zeros((camera.height, camera.width), bool)
    mask[150:330, 220:420] = True
    return TrainingSample(image, mask, camera, uv, pts, ["visible"] * n)


@pytest.mark.parametrize("camera", [PINHOLE, preset("kinect_v2"), TANGENTIAL], ids=["pinhole", "kinect", "tangential"])
@pytest.mark.parametrize("config", [ALL_ON, CROP_ON], ids=["warp", "crop"])
def test_projection_of_augmented_points_is_augmented_keypoints(camera, config):
    for seed in range(5):
        rng = np.random.default_rng(seed)
        s = scene(rng, camera)
        cw = config.draw(camera, s.mask, rng)
        uv = cw.warp_px[:2, :2] @ s.keypoints_px.T
        new_uv = uv.T + cw.warp_px[:2, 2]
        new_pts = s.points_camera_m @ cw.R_augmented_original.T
        np.testing.assert_allclose(project_points(cw.camera, new_pts), new_uv, atol=1e-6)
        np.testing.assert_allclose(new_pts[:, 2], s.points_camera_m[:, 2])          # depth unchanged


def test_distortion_kept_unrotated_would_be_wrong():
    """Negative control: the tangential test above needs the rotated coefficients."""
    rng = np.random.default_rng(0)
    s = scene(rng, TANGENTIAL)
    cw = camera_warp(TANGENTIAL, (640, 480), (1.0, 1.0), np.deg2rad(40), (331, 236), (331, 236))
    wrong = CameraIntrinsics(**{**cw.camera.to_json(), "distortion": TANGENTIAL.distortion})
    new_pts = s.points_camera_m @ cw.R_augmented_original.T
    expected = s.keypoints_px @ cw.warp_px[:2, :2].T + cw.warp_px[:2, 2]
    assert np.abs(project_points(wrong, new_pts) - expected).max() > 0.05
    assert rotated_distortion(preset("kinect_v2").distortion, 0.7) == preset("kinect_v2").distortion  # radial only


def test_sensor_tilt_cannot_be_rotated():
    tilted = CameraIntrinsics(640, 480, 600, 600, 320, 240, (0.1,) + (0.0,) * 11 + (0.01, 0.0))
    with pytest.raises(ValueError, match="tilt"):
        camera_warp(tilted, (640, 480), (1.0, 1.0), 0.3, (320, 240), (320, 240))
    camera_warp(tilted, (320, 240), (0.5, 0.5), 0.0, (320, 240), (160, 120))     # scale + shift is fine


@pytest.mark.parametrize("output_size", [(320, 256), None], ids=["shrink", "same-size"])
def test_drawn_disks_stay_on_their_keypoints(output_size):
    """Disks drawn at the keypoints, warped: their centroids land on the warped keypoints (measured error
    ~0.03 px; 0.1 px would catch a half-pixel convention slip)."""
    config = replace(ALL_ON, output_size=output_size)
    rng = np.random.default_rng(3)
    grid = np.stack(np.meshgrid(np.arange(80, 600, 80), np.arange(80, 440, 80)), -1).reshape(-1, 2)
    uv = grid + rng.uniform(-5, 5, grid.shape)
    z = rng.uniform(1.0, 3.0, len(uv))
    pts = np.column_stack([(uv[:, 0] - 320) / 615 * z, (uv[:, 1] - 240) / 615 * z, z])
    image = np.zeros((480, 640, 3), np.uint8)
    for u, v in uv:
        cv2.circle(image, (round(u * 16), round(v * 16)), 12 * 16, (255, 255, 255), -1, cv2.LINE_AA, shift=4)
    s = TrainingSample(image, image[..., 0] > 127, PINHOLE, uv, pts, ["visible"] * len(uv))
    checked = 0
    for _ in range(4):
        out = config(s, rng)
        grey = out.image[..., 0].astype(float)
        half = 12 * np.linalg.norm(out.warp_px[:2, :2], axis=0).max() + 3     # disk radius here, and a margin
        for (u, v) in out.keypoints_px:
            if not in_image(out.camera, [[u, v]], margin_px=half + 1)[0]:
                continue
            u0, u1, v0, v1 = int(u - half), int(u + half) + 1, int(v - half), int(v + half) + 1
            win = grey[v0:v1, u0:u1]
            vv, uu = np.mgrid[v0:v1, u0:u1]
            centroid = np.array([(win * uu).sum(), (win * vv).sum()]) / win.sum()
            assert np.linalg.norm(centroid - (u, v)) < 0.1
            checked += 1
    assert checked >= 20


def test_crop_resize_matches_intrinsics_formula_and_cv2_resize():
    rng = np.random.default_rng(1)
    box, size = (100, 60, 120, 90), (240, 180)
    cw = crop_warp(PINHOLE, box, size)
    sx, sy = size[0] / box[2], size[1] / box[3]
    assert (cw.camera.fx, cw.camera.fy) == pytest.approx((615 * sx, 615 * sy))
    assert cw.camera.cx == pytest.approx((320 - box[0] + 0.5) * sx - 0.5)
    assert cw.camera.cy == pytest.approx((240 - box[1] + 0.5) * sy - 0.5)
    smooth = cv2.GaussianBlur(rng.integers(0, 256, (480, 640, 3), dtype=np.uint8), (0, 0), 3)
    ours = warp_image(smooth, cw.warp_px, size).astype(int)
    theirs = cv2.resize(smooth[60:150, 100:220], size, interpolation=cv2.INTER_LINEAR).astype(int)
    assert np.abs(ours - theirs)[2:-2, 2:-2].max() <= 1


def test_integer_shift_moves_a_lit_pixel_exactly():
    image = np.zeros((480, 640, 3), np.uint8)
    image[200, 300] = (10, 200, 255)
    cw = camera_warp(PINHOLE, (640, 480), (1.0, 1.0), 0.0, (320, 240), (320 + 7, 240 - 4))
    out = warp_image(image, cw.warp_px, (640, 480))
    assert np.argwhere(out.any(axis=2)).tolist() == [[196, 307]]
    assert out[196, 307].tolist() == [10, 200, 255]
    assert (cw.camera.cx, cw.camera.cy) == pytest.approx((327, 236))


def test_quarter_turn_about_the_principal_point():
    cam = CameraIntrinsics(480, 480, 500.0, 500.0, 239.5, 239.5)
    image = np.random.default_rng(0).integers(0, 256, (480, 480, 3), dtype=np.uint8)
    cw = camera_warp(cam, (480, 480), (1.0, 1.0), np.pi / 2, (239.5, 239.5), (239.5, 239.5))
    out = warp_image(image, cw.warp_px, (480, 480))
    # (cx + a, cy + b) -> (cx - b, cy + a): pixel (300, 250) goes to (229, 300); content turns clockwise
    assert np.array_equal(out[300, 229], image[250, 300])
    assert np.array_equal(out, np.rot90(image, k=-1))
    assert (cw.camera.cx, cw.camera.cy) == pytest.approx((239.5, 239.5))


def test_keypoints_pushed_out_become_out_of_frame():
    uv = np.array([[630.0, 240.0], [320.0, 240.0], [300.0, 200.0], [10.0, 10.0]])
    pts = np.column_stack([(uv[:, 0] - 320) / 615 * 2, (uv[:, 1] - 240) / 615 * 2, np.full(4, 2.0)])
    s = TrainingSample(np.zeros((480, 640, 3), np.uint8), np.zeros((480, 640), bool), PINHOLE, uv, pts,
                       ["visible", "occluded", "visible", "out_of_frame"])
    out = apply_camera_warp(s, camera_warp(PINHOLE, (640, 480), (1.0, 1.0), 0.0, (320, 240), (350, 240)))
    assert out.visibility == ["out_of_frame", "occluded", "visible", "out_of_frame"]
    np.testing.assert_allclose(out.keypoints_px[:, 0], uv[:, 0] + 30)


def test_occluders_mark_covered_keypoints_and_remove_mask():
    rng = np.random.default_rng(5)
    s = scene(rng, PINHOLE, 200)
    s.mask[:] = False
    s.mask[100:400, 100:500] = True
    vis = ["visible"] * 199 + ["out_of_frame"]
    config = OccluderConfig(size_range=(0.3, 0.5), near_robot_probability=1.0)
    occ = cutout_occluders(s.image, s.mask, s.keypoints_px, vis, rng, config, count=3)
    assert occ.covered.any() and not (occ.mask & occ.covered).any()
    assert np.array_equal(occ.mask, s.mask & ~occ.covered)
    assert np.array_equal(occ.image[~occ.covered], s.image[~occ.covered])
    iu, iv = np.floor(s.keypoints_px + 0.5).astype(int).T
    under = occ.covered[iv, iu]
    assert under.sum() >= 5
    assert [v for v, c in zip(occ.visibility[:199], under) if c] == ["occluded"] * int(under[:199].sum())
    assert [v for v, c in zip(occ.visibility[:199], under) if not c] == ["visible"] * int((~under[:199]).sum())
    assert occ.visibility[199] == "out_of_frame"


def test_background_replacement_keeps_the_robot():
    rng = np.random.default_rng(2)
    image = rng.integers(0, 256, (240, 320, 3), dtype=np.uint8)
    mask = np.zeros((240, 320), np.uint8)
    cv2.circle(mask, (160, 120), 70, 1, -1)
    mask = mask.astype(bool)
    feather = 1.0
    alpha = feather_alpha(mask, feather)
    out = replace_background(image, mask, np.full((100, 150, 3), (0, 255, 0), np.uint8), rng, feather)
    inner = cv2.erode(mask.astype(np.uint8), np.ones((11, 11), np.uint8)).astype(bool)      # 5 px > 4 sigma
    outer = ~cv2.dilate(mask.astype(np.uint8), np.ones((11, 11), np.uint8)).astype(bool)
    assert np.array_equal(out[inner], image[inner])
    assert (out[outer] == (0, 255, 0)).all()
    edge = mask & ~inner
    assert 0 < alpha[edge].min() < 1 and (out[edge] != image[edge]).any()
    procedural = random_background(rng, (320, 240))
    out2 = replace_background(image, mask, procedural, rng, feather)
    assert np.array_equal(out2[inner], image[inner]) and np.array_equal(out2[outer], procedural[outer])


@pytest.mark.parametrize("kind", ["noise", "stripes", "tiles", "blobs", None])
def test_random_backgrounds(kind):
    a = random_background(np.random.default_rng(7), (96, 64), kind=kind)
    b = random_background(np.random.default_rng(7), (96, 64), kind=kind)
    assert a.shape == (64, 96, 3) and a.dtype == np.uint8 and np.array_equal(a, b)
    assert a.std() > 3
    photo = np.full((50, 70, 3), 9, np.uint8)
    assert (random_background(np.random.default_rng(0), (96, 64), [photo], image_probability=1.0) == 9).all()
    with pytest.raises(ValueError, match="valid: noise"):
        random_background(np.random.default_rng(0), (8, 8), kind="marble")


def test_photometric():
    rng = np.random.default_rng(4)
    image = cv2.GaussianBlur(rng.integers(0, 256, (120, 160, 3), dtype=np.uint8), (0, 0), 2)
    assert np.array_equal(photometric(image, rng, NO_PHOTOMETRIC), image)
    outs = [photometric(image, np.random.default_rng(i)) for i in range(4)]
    assert all(o.shape == image.shape and o.dtype == np.uint8 for o in outs)
    assert all(np.abs(o.astype(int) - image).mean() > 1 for o in outs)


def full_config() -> AugmentConfig:
    return AugmentConfig(geometric=ALL_ON, background_probability=1.0, occluder_probability=1.0)


def test_augment_sample_is_reproducible_and_keeps_labels_true():
    s = scene(np.random.default_rng(0), preset("kinect_v2").scaled(1.25))
    run = [augment_sample(s, np.random.default_rng([0, epoch, 3]), full_config()) for epoch in (0, 0, 1)]
    same, other = run[1], run[2]
    for name in ("image", "mask", "keypoints_px", "points_camera_m", "warp_px"):
        assert np.array_equal(getattr(run[0], name), getattr(same, name))
    assert run[0].visibility == same.visibility and run[0].camera == same.camera
    assert not np.array_equal(run[0].image, other.image) and not np.allclose(run[0].warp_px, other.warp_px)
    for out in run:
        assert out.image.shape == (256, 320, 3) and out.mask.shape == (256, 320)
        np.testing.assert_allclose(project_points(out.camera, out.points_camera_m), out.keypoints_px, atol=1e-6)
        gone = ~in_image(out.camera, out.keypoints_px)
        assert all(out.visibility[k] == "out_of_frame" for k in np.flatnonzero(gone))


def test_training_sample_of_a_dataset_sample():
    from armsight.labeler.dataset import Sample

    sample = Sample("s/000001", "ur3", "rgb/s/000001.png", None, "mask/s/000001.png", [0.0] * 2,
                    [[0.1, 0.0, 2.0], [0.2, 0.1, 2.0]], [0.0, 0.0, 2.0], [[350.0, 240.0], [None, None]],
                    ["visible", "out_of_frame"], base_px=[320.0, 240.0], base_visibility="occluded")
    ts = training_sample_of(np.zeros((480, 640, 3), np.uint8), np.zeros((480, 640), np.uint8), PINHOLE, sample)
    assert ts.visibility == ["occluded", "visible", "out_of_frame"]
    assert ts.points_camera_m.shape == (3, 3) and ts.mask.dtype == bool
    np.testing.assert_allclose(ts.keypoints_px[:2], [[320, 240], [350, 240]])
    assert np.isnan(ts.keypoints_px[2]).all()


def test_bad_configs_are_refused():
    with pytest.raises(ValueError, match="scale_range"):
        GeometricAugment(scale_range=(1.2, 0.8))
    with pytest.raises(ValueError, match="crop_probability"):
        GeometricAugment(crop_probability=1.5)
    with pytest.raises(ValueError, match="box"):
        crop_warp(PINHOLE, (0, 0, 0, 10), (64, 64))


def test_no_augmentation_is_the_plain_resize():
    """With every probability 0 the warp is the resize to the output size (CameraIntrinsics.scaled)."""
    still = GeometricAugment(output_size=(320, 240), scale_probability=0.0, shift_probability=0.0,
                             rotation_probability=0.0)
    cw = still.draw(PINHOLE, np.zeros((480, 640), bool), np.random.default_rng(0))
    want = PINHOLE.scaled(0.5)
    assert (cw.camera.width, cw.camera.height) == (want.width, want.height)
    np.testing.assert_allclose(cw.camera.K, want.K, atol=1e-12)
    np.testing.assert_allclose(cw.R_augmented_original, np.eye(3))
