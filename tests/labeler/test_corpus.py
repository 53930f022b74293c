"""The corpus simulator: a dataset whose labels are the simulation's truth, rooms that fill every view,
clutter, shadows, varied cameras, reproducible from the seed whatever the number of workers."""

from __future__ import annotations

import json

import numpy as np
import pytest

from armsight.labeler.camera import CameraIntrinsics, in_image, preset, project_points
from armsight.labeler.simulate.cameras import CAMERA_MODELS, corpus_camera, fit_to_side, random_camera
from armsight.labeler.simulate.corpus import CorpusConfig, CorpusRenderer, keypoint_labels, make_corpus, plan_placement

SMALL = dict(placements=3, frames=2, seed=5, workers=0)


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    out = tmp_path_factory.mktemp("corpus") / "ds"
    summary = make_corpus(CorpusConfig(**SMALL), out)
    return out, summary


@pytest.fixture(scope="module")
def renderer():
    r = CorpusRenderer()
    yield r
    r.close()


def test_corpus_is_a_dataset_with_truth_labels(corpus):
    from armsight.estimator.data.datasets import load_datasets
    from armsight.labeler.dataset import read_dataset

    out, summary = corpus
    ds = read_dataset(out)
    assert summary["frames"] == len(ds.samples) == 6 and summary["placements"] == 3
    assert set(ds.meta["sessions"]) == {"c5-0000", "c5-0001", "c5-0002"}
    assert {s.robot for s in ds.samples} == {"ur3", "ur5", "ur10"}   # the family in turn
    loaded = load_datasets([out])
    assert len(loaded.items) == 6
    for s in ds.samples:
        cam = CameraIntrinsics.from_json(ds.meta["cameras"][s.session])
        meta = ds.meta["sessions"][s.session]
        assert meta["camera_model"] in CAMERA_MODELS and max(cam.width, cam.height) <= 640
        T = np.array(meta["T_camera_base"])
        assert np.allclose(T[:3, 3], s.base_camera_m)
        # the pixels are the projections of the 3D labels through the session's camera
        px = project_points(cam, np.array(s.joints_camera_m))
        for p, q, v in zip(px, s.joints_px, s.joint_visibility):
            assert v in ("visible", "occluded", "out_of_frame")
            if q is not None:
                assert np.allclose(p, q, atol=1e-6)
            if v != "out_of_frame":
                assert in_image(cam, np.array([q]))[0]
        mask = ds.load_mask(s)
        rgb = ds.load_rgb(s)
        assert mask.shape == rgb.shape[:2] == (cam.height, cam.width)
        assert s.depth is None
    assert any(ds.load_mask(s).any() for s in ds.samples)


def test_every_pixel_sees_the_room_or_something_in_it(renderer):
    config = CorpusConfig(**SMALL)
    seen_clutter = 0
    for k in range(4):
        plan = plan_placement(config, k, renderer.models)
        renderer._build(plan)
        objects = [f"robot:{plan.robot}", *renderer._placement_objects]
        _, index = renderer.renderer.render_depth(objects)
        assert (index > 0).all(), f"placement {k}: {(index == 0).sum()} pixels of the image are void"
        if "clutter" in objects:
            seen_clutter += bool((index == objects.index("clutter") + 1).any())
        assert len(plan.lab.clutter) > 0 and plan.lab.summary["clutter"]
    assert seen_clutter >= 3


def test_shadows_darken_and_only_darken(renderer):
    config = CorpusConfig(**SMALL)
    plan = plan_placement(config, 1, renderer.models)
    renderer._build(plan)
    r = renderer.renderer
    r.set_poses(f"robot:{plan.robot}", np.linalg.inv(plan.T_base_camera)
                @ renderer.models.model(plan.robot).fk(plan.q[0]).T_base_geometries)
    lit, _ = r.render_color(shadows=False)
    shaded, _ = r.render_color(shadows=True)
    diff = shaded.astype(int) - lit.astype(int)
    darker = (diff.sum(-1) < -30).mean()
    assert darker > 0.002, "no shadow in view"
    assert (diff.sum(-1) > 30).mean() < 0.001, "a shadow pass must not brighten anything"


def test_keypoint_visibility_from_index_and_depth():
    cam = CameraIntrinsics(20, 10, 10.0, 10.0, 9.0, 4.0)
    index = np.zeros((10, 20), np.uint8)
    depth = np.zeros((10, 20), np.float32)
    index[4, 9], depth[4, 9] = 2, 1.0      # something else, 1 m away, at the centre pixel
    index[4, 14], depth[4, 14] = 1, 1.9    # the robot itself
    pts = np.array([[0.0, 0.0, 2.0],       # centre, behind the 1 m object: occluded
                    [0.0, 0.0, 1.01],      # centre, within the margin of it: visible
                    [1.0, 0.0, 2.0],       # u = 14: the robot itself: visible
                    [5.0, 0.0, 2.0],       # off the image
                    [0.0, 0.0, -1.0]])     # behind the camera
    px, vis = keypoint_labels(cam, pts, index, depth, 0.03)
    assert vis == ["occluded", "visible", "visible", "out_of_frame", "out_of_frame"]
    assert px[4] is None and np.allclose(px[0], [9.0, 4.0])


def test_camera_models():
    rng = np.random.default_rng(0)
    for name in CAMERA_MODELS:
        cam = corpus_camera(name, rng, 640)
        assert max(cam.width, cam.height) <= 640
    d455 = preset("realsense_d455")
    small = fit_to_side(d455, 640)
    assert (small.width, small.height) == (640, 360)
    assert np.isclose(small.fx / small.width, d455.fx / d455.width)   # same field of view
    fovs = []
    for _ in range(200):
        c = random_camera(rng)
        fovs.append(np.degrees(2 * np.arctan(c.width / 2 / c.fx)))
        assert abs(c.cx - c.width / 2) < 0.03 * c.width
    assert 45 <= min(fovs) and max(fovs) <= 95 and np.ptp(fovs) > 35
    sides = {max(c.width, c.height) for c in (corpus_camera("random", rng, 640) for _ in range(50))}
    assert len(sides) > 10 and 384 <= min(sides) and max(sides) <= 640      # resolutions vary too
    with pytest.raises(ValueError, match="unknown camera model"):
        corpus_camera("gopro", rng, 640)


def test_same_seed_same_dataset_whatever_the_workers(tmp_path):
    config = dict(placements=2, frames=2, seed=9)
    a = make_corpus(CorpusConfig(**config, workers=1), tmp_path / "a")
    b = make_corpus(CorpusConfig(**config, workers=2), tmp_path / "b")
    assert a["frames"] == b["frames"] == 4
    assert (tmp_path / "a" / "samples.jsonl").read_text() == (tmp_path / "b" / "samples.jsonl").read_text()
    for f in sorted((tmp_path / "a").rglob("*.png")):
        assert f.read_bytes() == (tmp_path / "b" / f.relative_to(tmp_path / "a")).read_bytes(), f
    other = make_corpus(CorpusConfig(**{**config, "seed": 10}, workers=1), tmp_path / "c")
    assert other["frames"] == 4
    assert (tmp_path / "c" / "samples.jsonl").read_text() != (tmp_path / "a" / "samples.jsonl").read_text()
    meta = json.loads((tmp_path / "a" / "dataset.json").read_text())
    assert meta["labels"] == "simulation truth" and meta["corpus_config"]["seed"] == 9
