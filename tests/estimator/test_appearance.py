"""Appearance randomisation changes how an image looks, never its labels: synthetic scenes, seeded."""

from __future__ import annotations

import socket
from dataclasses import replace

import cv2
import numpy as np
import pytest

from armsight.estimator.data import augment
from armsight.estimator.data.appearance import (
    LUMA,
    NO_APPEARANCE,
    PHOTO_LICENCES,
    AppearanceConfig,
    illumination_gain,
    photo_background,
    photo_backgrounds,
    recolour_robot,
    relight,
)
from armsight.estimator.data.augment import (
    NO_PHOTOMETRIC,
    AugmentConfig,
    GeometricAugment,
    TrainingSample,
    augment_sample,
    cutout_occluders,
    photometric,
    random_background,
    replace_background,
    with_appearance,
)
from armsight.labeler.camera import CameraIntrinsics, project_points

CAMERA = CameraIntrinsics(256, 212, 183.0, 183.0, 127.5, 105.5)
STILL = GeometricAugment(scale_probability=0.0, shift_probability=0.0, rotation_probability=0.0)
ONLY_MATERIAL = replace(NO_APPEARANCE, material_probability=1.0)
ONLY_LIGHT = replace(NO_APPEARANCE, gradient_probability=1.0, light_blob_probability=1.0, shadow_probability=1.0,
                     vignette_probability=1.0, white_balance_probability=1.0, chroma_noise_probability=1.0)


def robot_scene(seed: int = 0) -> TrainingSample:
    """A shaded two-colour 'arm' (thick lines, blue caps on grey links) on a textured background, with its
    keypoints projected from known 3D points."""
    rng = np.random.default_rng(seed)
    image = cv2.GaussianBlur(rng.integers(40, 200, (212, 256, 3), dtype=np.uint8), (0, 0), 3)
    mask = np.zeros((212, 256), np.uint8)
    uv = np.array([[70.0, 180.0], [90.0, 90.0], [170.0, 60.0], [200.0, 120.0]])
    for a, b in zip(uv[:-1], uv[1:]):
        cv2.line(mask, tuple(int(x) for x in a), tuple(int(x) for x in b), 1, 18)
    mask = mask.astype(bool)
    shade = np.linspace(0.5, 1.0, 256, dtype=np.float32)[None, :, None]
    image[mask] = (np.broadcast_to(shade * np.float32([150, 155, 160]), image.shape))[mask].astype(np.uint8)
    for u, v in uv:
        cv2.circle(image, (int(u), int(v)), 9, (60, 140, 230), -1)
    z = np.array([1.5, 1.6, 1.7, 1.8])
    pts = np.column_stack([(uv[:, 0] - CAMERA.cx) / CAMERA.fx * z, (uv[:, 1] - CAMERA.cy) / CAMERA.fy * z, z])
    return TrainingSample(image, mask, CAMERA, project_points(CAMERA, pts), pts, ["visible"] * 4)


def test_labels_are_untouched_and_the_image_changes():
    s = robot_scene()
    config = with_appearance(AugmentConfig(geometric=STILL, background_probability=1.0, occluder_probability=0.0),
                             wide=True)
    for seed in range(6):
        out = augment_sample(s, np.random.default_rng([seed, 0, 1]), config)
        assert np.array_equal(out.mask, s.mask) and np.array_equal(out.keypoints_px, s.keypoints_px)
        assert np.array_equal(out.points_camera_m, s.points_camera_m) and out.visibility == s.visibility
        assert out.camera == s.camera and not np.array_equal(out.image, s.image)
    before = s.image.copy()
    recolour_robot(s.image, s.mask, np.random.default_rng(0), ONLY_MATERIAL)
    relight(s.image, np.random.default_rng(0), ONLY_LIGHT)
    assert np.array_equal(s.image, before)                                        # inputs not written


def test_reproducible_from_the_seed():
    s = robot_scene()
    config = with_appearance(AugmentConfig(background_probability=1.0), wide=True)
    a, b, c = (augment_sample(s, np.random.default_rng([0, epoch, 5]), config) for epoch in (0, 0, 1))
    assert np.array_equal(a.image, b.image) and np.array_equal(a.mask, b.mask)
    assert not np.array_equal(a.image, c.image)


def test_identity_config_changes_nothing_and_draws_nothing():
    s = robot_scene()
    rng = np.random.default_rng(3)
    state = rng.bit_generator.state
    assert recolour_robot(s.image, s.mask, rng, NO_APPEARANCE) is s.image
    assert relight(s.image, rng, NO_APPEARANCE) is s.image
    assert rng.bit_generator.state == state
    assert AugmentConfig().appearance == NO_APPEARANCE == with_appearance(AugmentConfig(), wide=False).appearance
    config = AugmentConfig(background_probability=1.0, occluder_probability=1.0)
    for seed in range(3):                         # augment_sample as it was before appearance.py, draw for draw
        rng = np.random.default_rng(seed)
        want = config.geometric(s, rng)
        h, w = want.mask.shape
        rng.random()
        want.image = replace_background(want.image, want.mask, random_background(rng, (w, h)), rng)
        rng.random()
        occ = cutout_occluders(want.image, want.mask, want.keypoints_px, want.visibility, rng, config.occluders)
        want.image = photometric(occ.image, rng, config.photometric)
        got = augment_sample(s, np.random.default_rng(seed), config)
        assert np.array_equal(got.image, want.image) and np.array_equal(got.mask, occ.mask)


def test_recolour_changes_robot_pixels_only_and_keeps_the_shading():
    s = robot_scene()
    for seed in range(8):
        out = recolour_robot(s.image, s.mask, np.random.default_rng(seed), ONLY_MATERIAL)
        assert np.array_equal(out[~s.mask], s.image[~s.mask])
        assert np.abs(out[s.mask].astype(int) - s.image[s.mask]).mean() > 2
    # one tone, no gloss, texture or gamma: the new luminance is the rendered one times a constant
    flat = replace(ONLY_MATERIAL, two_tone_probability=0.0, shading_gamma_range=(1.0, 1.0))
    out = recolour_robot(s.image, s.mask, np.random.default_rng(0), flat)
    grey = (s.image[s.mask] @ LUMA).astype(float)
    new = (out[s.mask] @ LUMA).astype(float)
    assert np.corrcoef(grey, new)[0, 1] > 0.97


def test_lighting_changes_the_background_too_smoothly_at_constant_exposure():
    s = robot_scene()
    out = relight(s.image, np.random.default_rng(2), replace(NO_APPEARANCE, gradient_probability=1.0))
    assert np.abs(out[~s.mask].astype(int) - s.image[~s.mask]).mean() > 2
    grey = np.full((212, 256, 3), 100, np.uint8)
    spatial = replace(ONLY_LIGHT, white_balance_probability=0.0, chroma_noise_probability=0.0,
                      light_blob_gain_range=(0.3, 0.6))
    for seed in range(5):
        lit = relight(grey, np.random.default_rng(seed), spatial).astype(float)
        assert abs(lit.mean() - 100) < 6                                          # auto exposure: mean kept
        # no pixel-level structure (a field drawn at quarter resolution, bilinear between): the mean |Laplacian|
        # of the lit grey card (rounding steps included) stays under 2 levels; per-pixel noise of std 2 gives ~7
        assert np.abs(cv2.Laplacian(lit, cv2.CV_64F)).mean() < 2.0
    metered = replace(NO_APPEARANCE, exposure_probability=1.0, exposure_target_range=(0.5, 0.5))
    dark = relight(np.full((212, 256, 3), 60, np.uint8), np.random.default_rng(0), metered)
    assert abs(dark.mean() - 127.5) < 1.0                                         # metered to half of full scale
    gain = illumination_gain(np.random.default_rng(0), (256, 212), ONLY_LIGHT)
    assert gain.shape == (53, 64, 3) and gain.dtype == np.float32 and gain.min() > 0


def test_photo_backgrounds_ship_with_the_package_and_need_no_network(monkeypatch):
    def no_network(*args, **kwargs):
        raise AssertionError("photo_backgrounds tried the network")

    monkeypatch.setattr(socket.socket, "connect", no_network)
    photos = photo_backgrounds.__wrapped__()                                      # uncached: really reads
    assert len(photos) == len(PHOTO_LICENCES) >= 10
    for p in photos:
        assert p.dtype == np.uint8 and p.ndim == 3 and p.shape[2] == 3
        assert 150 <= min(p.shape[:2]) and max(p.shape[:2]) <= 640 and not p.flags.writeable
    assert np.mean([p.std() for p in photos]) > 20                                # photographs, not flat fills
    assert photo_backgrounds() is photo_backgrounds()                             # cached per process
    a = photo_background(np.random.default_rng(4), (256, 212), photos, 1.0)
    assert a.shape == (212, 256, 3) and a.dtype == np.uint8
    assert np.array_equal(a, photo_background(np.random.default_rng(4), (256, 212), photos, 1.0))


def test_default_background_draw_uses_the_photos_only_when_none_are_passed(monkeypatch):
    s = robot_scene()
    flat_photo = np.full((150, 200, 3), 77, np.uint8)
    monkeypatch.setattr(augment, "photo_backgrounds", lambda: (flat_photo,))
    config = AugmentConfig(geometric=STILL, background_probability=1.0, occluder_probability=0.0,
                           photometric=NO_PHOTOMETRIC,
                           appearance=replace(NO_APPEARANCE, photo_background_probability=1.0))
    outer = ~cv2.dilate(s.mask.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    out = augment_sample(s, np.random.default_rng(0), config)
    assert (out.image[outer].std(axis=0) == 0).all()                              # the flat photo, colour-shifted
    mine = np.full((64, 64, 3), (0, 255, 0), np.uint8)
    for seed in range(6):              # passed backgrounds: the passed image (flat green) or a procedural one
        region = augment_sample(s, np.random.default_rng(seed), config, backgrounds=[mine]).image[outer]
        assert (region == mine[0, 0]).all() or region.std(axis=0).min() > 0


def test_bad_configs_are_refused():
    with pytest.raises(ValueError, match="material_probability"):
        AppearanceConfig(material_probability=1.5)
    with pytest.raises(ValueError, match="gloss_range"):
        AppearanceConfig(gloss_range=(0.6, 0.1))
    with pytest.raises(ValueError, match="gradient_range"):
        AppearanceConfig(gradient_range=(-0.2, 0.5))
    with pytest.raises(ValueError, match="chroma_noise_max"):
        AppearanceConfig(chroma_noise_max=-0.1)
    with pytest.raises(ValueError, match="vignette_range"):
        AppearanceConfig(vignette_range=(0.5, 1.0))
    with pytest.raises(ValueError, match="exposure_target_range"):
        AppearanceConfig(exposure_target_range=(0.0, 0.5))
    with pytest.raises(TypeError, match="AppearanceConfig"):
        AugmentConfig(appearance="wide")
