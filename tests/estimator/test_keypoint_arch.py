"""The keypoint arch end to end: targets that stay true through augmentation, training and reloading,
transfer to a robot with more joints, the pipeline's pixel bookkeeping, and ``predict`` with another camera
and with joint readings."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from armsight.estimator.data.datasets import ArmDataset, collate, load_datasets
from armsight.estimator.evaluation.validation import model_outputs
from armsight.estimator.inference.pipeline import crop_box, full_from_input_px, mask_from_crop
from armsight.estimator.inference.predict import frame_number, predict_images
from armsight.estimator.networks.checkpoint import load_run
from armsight.estimator.networks.keypoint_model import KeypointEstimator, camera_for_input
from armsight.estimator.training.config import keypoint_augment
from armsight.estimator.training.loop import train
from armsight.estimator.training.transfer import (
    FeatureCache,
    HeadsOnly,
    freeze_for_transfer,
    is_trainable_in_transfer,
    trainable_prefixes,
    transfer_model,
)
from armsight.labeler.camera import CameraIntrinsics, preset, project_points
from armsight.labeler.errors import InputError
from armsight.labeler.session import read_joint_readings

from .conftest import small_config


def _dataset(path, augment=None, size=(96, 80)):
    data = load_datasets([path])
    robots = sorted(data.robots)
    reach = {r: 0.9 for r in robots}
    n = max(len(j) for j in data.robots.values())
    return ArmDataset(data.items, robots, n, size, augment, seed=3, reach_m=reach)


def test_keypoint_targets_stay_true_through_every_augmentation(sim_ur5_dataset):
    ds = _dataset(sim_ur5_dataset, keypoint_augment(crop_probability=0.5))
    checked = 0
    for epoch in range(4):
        ds.set_epoch(epoch)
        for i in range(0, len(ds), 3):
            row = ds[i]
            K = row["K_input"].double().numpy()
            cam = CameraIntrinsics(96, 80, K[0, 0], K[1, 1], K[0, 2], K[1, 2], tuple(row["distortion"][:5].tolist()))
            pts = row["points_camera_m"].double().numpy()
            valid = row["keypoint_valid"].numpy()
            uv = project_points(cam, pts)
            assert np.allclose(uv[valid], row["keypoints_px"].numpy()[valid], atol=1e-3)
            # the 3D targets turned with the camera: joints and base are the keypoints' rows
            assert torch.allclose(row["base"], row["points_camera_m"][0], atol=1e-5)
            assert torch.allclose(row["joints"], row["points_camera_m"][1:7], atol=1e-5)
            # a valid keypoint lies on the image; the true depth is unchanged by a turn about z
            assert np.all((uv[valid] > -0.5) & (uv[valid] < (95.5, 79.5)))
            z0 = np.asarray(ds.items[i].sample.base_camera_m)[2]
            assert abs(pts[0, 2] - z0) < 1e-5
            checked += int(valid.sum())
    assert checked > 100


def test_keypoint_run_trains_and_reloads(ur5_keypoint_run):
    result = ur5_keypoint_run
    assert result.log[-1]["train_total"] < 0.6 * result.log[0]["train_total"]
    model, meta = load_run(result.run_dir)
    assert isinstance(model, KeypointEstimator) and meta["arch"] == "keypoint"
    assert model.config.input_width == 96 and model.config.reach_m["ur5"] > 0.8
    x = torch.rand(1, 3, 80, 96)
    K = torch.as_tensor(camera_for_input(preset("kinect_v2"), (96, 80)).K, dtype=torch.float32)[None]
    a = model_outputs(model, (x,), {"K_input": K})
    b = model_outputs(result.model.eval(), (x,), {"K_input": K})
    for u, v in zip(a, b):
        assert torch.allclose(u, v, atol=1e-5)
    # the 2D readout was chosen on the validation frames at the end, and the checkpoint keeps the choice
    readout = meta["keypoint_readout"]
    figures = {int(w): v for w, v in readout["val_joint_error_median_cm"].items()}
    assert set(figures) == {0, 2} and readout["chosen"] == min(figures, key=figures.get)
    assert model.config.keypoint_window_cells == readout["chosen"]


def test_validation_of_the_keypoint_run_beats_the_training_mean_on_its_frames(ur5_keypoint_run):
    # one recording: frame split (not held-out); the model must at least have learnt its frames' geometry
    last, base = ur5_keypoint_run.log[-1], ur5_keypoint_run.meta["val_baseline"]
    assert last["val_joint_error_median_cm"] < base["joint_error_median_cm"]


def test_transfer_of_the_keypoint_arch_adds_keypoints_and_trains_only_the_heads(ur5_keypoint_run, synthetic_iiwa,
                                                                                  tmp_path):
    base, _ = load_run(ur5_keypoint_run.run_dir)
    model = transfer_model(base, {"iiwa": [f"j{i}" for i in range(7)]}, reach_m={"iiwa": 1.2})
    assert model.config.robots == ["ur5", "iiwa"] and model.config.n_keypoints == 8
    assert model.net.heatmap_head.out_channels == 8
    assert torch.equal(model.net.heatmap_head.weight[7], base.net.heatmap_head.weight[6])   # copied wrist
    assert torch.equal(model.net.stem[0].weight, base.net.stem[0].weight)
    trainable = freeze_for_transfer(model)
    assert trainable and all(n.startswith(trainable_prefixes(model)) for n in trainable)
    assert not model.net.stem[0].weight.requires_grad

    result = train(small_config(synthetic_iiwa, tmp_path / "t", epochs=2, base_run=str(ur5_keypoint_run.run_dir),
                                transfer=True))
    new, _ = load_run(result.run_dir)
    old = base.state_dict()
    for k, v in new.state_dict().items():
        if not is_trainable_in_transfer(k, trainable_prefixes(new)):
            assert torch.equal(v, old[k]), f"frozen {k} changed"
    assert result.meta["arch"] == "keypoint" and "feature cache" in " ".join(result.notes)


def test_a_transfer_with_every_layer_fine_tuned_trains_the_trunk_too(ur5_keypoint_run, synthetic_iiwa, tmp_path):
    from armsight.estimator.training.config import TrainConfig

    base, _ = load_run(ur5_keypoint_run.run_dir)
    model = transfer_model(base, {"iiwa": [f"j{i}" for i in range(7)]}, reach_m={"iiwa": 1.2})
    assert len(freeze_for_transfer(model, "all")) == len(list(model.parameters()))
    with pytest.raises(ValueError, match="transfer layers"):
        freeze_for_transfer(model, "trunk")
    config = small_config(synthetic_iiwa, tmp_path / "t", epochs=1, base_run=str(ur5_keypoint_run.run_dir),
                          transfer=True, transfer_layers="all")
    assert config.to_json()["transfer_layers"] == "all"
    assert "transfer_layers" not in TrainConfig(["d"], "o").to_json()     # the default: keys as before it
    assert TrainConfig.from_json(config.to_json()).transfer_layers == "all"
    result = train(config)
    new, _ = load_run(result.run_dir)
    assert not torch.equal(new.net.stem[0].weight, base.net.stem[0].weight)    # the trunk moved
    assert "feature cache" not in " ".join(result.notes)                     # augmented images, no cache


def test_a_transferred_robot_starts_as_the_likeliest_type_on_its_images(ur5_keypoint_run, synthetic_iiwa):
    from armsight.estimator.training.build import NEW_TYPE_MARGIN, init_new_types

    base, _ = load_run(ur5_keypoint_run.run_dir)
    model = transfer_model(base, {"iiwa": [f"j{i}" for i in range(7)]}, reach_m={"iiwa": 1.2})
    data = load_datasets([synthetic_iiwa])
    ds = ArmDataset(data.items, model.config.robots, 7, (96, 80), reach_m=model.config.reach_m)
    indices = list(range(len(ds)))
    images = torch.stack([ds[i]["image"] for i in indices])

    def gap():
        with torch.no_grad():
            logits = model.eval().raw(images).type_logits
        return logits[:, 1] - logits[:, 0]                                  # iiwa minus ur5

    before = gap()
    shifts = init_new_types(model, ["ur5"], ds, indices)
    after = gap()
    assert set(shifts) == {"iiwa"}
    assert torch.allclose(after - before, torch.tensor(shifts["iiwa"]), atol=1e-5)   # one bias moved
    assert float(after.median()) == pytest.approx(NEW_TYPE_MARGIN, abs=0.01)
    assert (after > 0).float().mean() >= 0.5
    assert init_new_types(model, ["ur5", "iiwa"], ds, indices) == {}      # nothing new: nothing moves


def test_cached_and_uncached_keypoint_transfer_give_the_same_loss(ur5_keypoint_run, synthetic_iiwa, tmp_path):
    from armsight.estimator.networks.keypoint_losses import keypoint_loss

    base, _ = load_run(ur5_keypoint_run.run_dir)
    model = transfer_model(base, {"iiwa": [f"j{i}" for i in range(7)]}, reach_m={"iiwa": 1.2}).eval()
    freeze_for_transfer(model)
    data = load_datasets([synthetic_iiwa])
    ds = ArmDataset(data.items, model.config.robots, 7, (96, 80), reach_m=model.config.reach_m)
    cache = FeatureCache(model, ds, torch.device("cpu"), 64.0, tmp_path / "c")
    feats, targets = cache.batch([0, 3, 5])
    batch = collate([ds[i] for i in (0, 3, 5)])
    with torch.no_grad():
        cached = keypoint_loss(HeadsOnly(model)(*feats), targets)["total"]
        full = keypoint_loss(model.net(batch.pop("image")), batch)["total"]
    assert torch.allclose(cached, full, atol=1e-5)
    cache.close()


def test_full_from_input_px_inverts_the_resize():
    cam = preset("kinect_v2")
    size = (256, 212)
    pts = np.array([[0.1, -0.2, 2.0], [-0.5, 0.3, 1.5]])
    full = project_points(CameraIntrinsics(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy), pts)
    small = project_points(camera_for_input(CameraIntrinsics(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy),
                                            size), pts)
    assert np.allclose(full_from_input_px(small, (cam.width, cam.height), size), full, atol=1e-9)


def test_crop_box_holds_the_robot_with_the_input_aspect():
    mask = np.zeros((424, 512))
    mask[100:200, 300:340] = 1.0
    kp = np.array([[310.0, 90.0], [330.0, 210.0], [np.nan, np.nan]])
    u0, v0, w, h = crop_box(mask, kp, np.array([0.9, 0.9, 0.9]), 256 / 212)
    assert abs(w / h - 256 / 212) < 0.02
    assert u0 <= 300 and v0 <= 90 and u0 + w >= 340 and v0 + h >= 210
    assert crop_box(np.zeros((10, 10)), np.full((2, 2), np.nan), np.zeros(2), 1.0) is None


def test_the_crop_stage_mask_lands_where_the_crop_came_from():
    from armsight.estimator.data.augment import crop_warp, warp_image

    cam = CameraIntrinsics(512, 424, 365.0, 365.0, 256.0, 212.0)
    truth = np.zeros((424, 512), np.float32)
    truth[150:260, 300:316] = 1.0                 # a thin link, 16 px wide
    outside = np.full((424, 512), 0.25, np.float32)
    box, size = (260, 120, 121, 100), (256, 212)
    cw = crop_warp(cam, box, size)
    crop_prob = warp_image(truth, cw.warp_px, size)          # what a perfect crop stage would predict
    full = mask_from_crop(crop_prob[::4, ::4], np.linalg.inv(cw.warp_px), outside, size)   # a stride-4 head
    inside = np.zeros_like(truth, bool)
    inside[121:219, 261:380] = True                # the box, less its border pixels
    got, want = full[inside] >= 0.5, truth[inside] >= 0.5
    assert (got & want).sum() / (got | want).sum() > 0.85   # the stride-4 grid blurs the 16 px link's edges
    assert np.all(full[:, :255] == 0.25) and np.all(full[:115] == 0.25)    # outside the box: stage 1's
    assert full.shape == truth.shape and full.dtype == np.float32


def test_frame_number_is_the_last_number_in_the_name(tmp_path):
    assert frame_number(tmp_path / "000123.png") == 123
    assert frame_number(tmp_path / "cam2_frame_0042.jpg") == 42
    assert frame_number(tmp_path / "robot.png") is None


def test_joint_readings_file_errors_name_the_file_and_line(tmp_path):
    path = tmp_path / "joints.csv"
    path.write_text("frame,q0,q1\n0,0.1,0.2\n1,0.3,x\n")
    with pytest.raises(InputError, match="line 3.*not a number"):
        read_joint_readings(path, 2)
    path.write_text("frame,stamp,q0,q1\n4,0.5,0.1,0.2\n")
    assert np.allclose(read_joint_readings(path, 2)[4], [0.1, 0.2])


# ------------------------------------------------------------------------------------------ predict

@pytest.fixture(scope="module")
def two_camera_scene(tmp_path_factory):
    """One simulated UR5 scene seen by the Kinect v2 and by a 384x318 camera with the same lens (its images:
    the Kinect's through augment.crop_warp of the whole frame, which is exactly what that camera sees)."""
    import cv2

    from armsight.estimator.data.augment import crop_warp, warp_image
    from armsight.labeler.simulate.recorder import SimulateConfig, simulate_session

    root = tmp_path_factory.mktemp("two_cams")
    cam = preset("kinect_v2")
    simulate_session(SimulateConfig(robot="ur5", frames=2, seed=1, camera=cam, capture=False, kinect=None,
                                    workers=0), root / "kinect")
    cw = crop_warp(cam, (0, 0, cam.width, cam.height), (384, 318))
    (root / "small" / "session" / "rgb").mkdir(parents=True)
    for path in sorted((root / "kinect" / "session" / "rgb").glob("*.png")):
        image = cv2.imread(str(path))
        cv2.imwrite(str(root / "small" / "session" / "rgb" / path.name), warp_image(image, cw.warp_px, (384, 318)))
    return {"kinect": (root / "kinect", cam), "small": (root / "small", cw.camera)}


@pytest.mark.parametrize("window_cells, base_tol_m, joint_tol_m", [(0, 0.03, 0.05), (2, 0.08, 0.12)])
def test_predict_with_two_cameras_gives_the_same_3d(ur5_keypoint_run, two_camera_scene, tmp_path, monkeypatch,
                                                    window_cells, base_tol_m, joint_tol_m):
    """The network sees pixels only, so two cameras of one scene give one 3D answer. The default decoding
    (soft-argmax around the peak) is looser for this barely trained model: its flat heatmaps' peak cell can
    differ between the two images by a cell or two, which the whole-heatmap expectation smooths over."""
    import armsight.estimator.networks.keypoint_model as km

    whole = km.soft_argmax_2d
    monkeypatch.setattr(km, "soft_argmax_2d", lambda logits, stride, _w=0: whole(logits, stride, window_cells))
    records = {}
    for name, (folder, cam) in two_camera_scene.items():
        records[name] = predict_images(ur5_keypoint_run.run_dir, [folder / "session" / "rgb"], tmp_path / name, cam,
                                       fit=False)
    for a, b in zip(records["kinect"], records["small"]):
        assert np.linalg.norm(np.subtract(a["base_camera_m"], b["base_camera_m"])) < base_tol_m
        assert np.max(np.linalg.norm(np.subtract(a["joints_camera_m"], b["joints_camera_m"]), axis=1)) < joint_tol_m
        # and the wrong camera (the Kinect's for the small images) is refused or scaled, never silently used
    wrong = predict_images(ur5_keypoint_run.run_dir, [two_camera_scene["small"][0] / "session" / "rgb"],
                           tmp_path / "wrong", two_camera_scene["kinect"][1], fit=False)
    assert wrong[0]["camera"]["width"] == 384


def test_predict_camera_focal_length_scales_depth_and_keeps_rays(ur5_keypoint_run, two_camera_scene, tmp_path):
    # the same image through a lens of twice the focal length: the robot (same apparent size) is twice as far,
    # its depth extent (relative depths in robot-size units) unchanged, every ray at half the angle
    folder, kinect = two_camera_scene["kinect"]
    cam = CameraIntrinsics(kinect.width, kinect.height, kinect.fx, kinect.fy, kinect.cx, kinect.cy)
    long = CameraIntrinsics(cam.width, cam.height, 2 * cam.fx, 2 * cam.fy, cam.cx, cam.cy)
    a = predict_images(ur5_keypoint_run.run_dir, [folder / "session" / "rgb"], tmp_path / "a", cam, fit=False)
    b = predict_images(ur5_keypoint_run.run_dir, [folder / "session" / "rgb"], tmp_path / "b", long, fit=False)
    for ra, rb in zip(a, b):
        pa = np.array([ra["base_camera_m"]] + ra["joints_camera_m"])
        pb = np.array([rb["base_camera_m"]] + rb["joints_camera_m"])
        assert np.isclose(pb[0, 2], 2 * pa[0, 2], rtol=1e-4)
        assert np.allclose(pb[:, 2] - pb[0, 2], pa[:, 2] - pa[0, 2], atol=1e-4)
        assert np.allclose(pb[:, :2] / pb[:, 2:], pa[:, :2] / pa[:, 2:] / 2, atol=1e-5)
        assert ra["mode"] == rb["mode"] == "network"


def test_predict_with_joint_readings_lifts_by_pnp(ur5_keypoint_run, sim_ur5_dataset, tmp_path):
    # the training session's own frames: the network has learnt them, so its keypoints are good enough
    source = load_datasets([sim_ur5_dataset]).items[0]
    session = next(p for p in (sim_ur5_dataset.parent / "ur5").iterdir() if (p / "joints.csv").is_file())
    images = sorted((session / "rgb").glob("*.png"))[:4]
    lines = (session / "joints.csv").read_text().splitlines()
    kept = [lines[0]] + [row for row in lines[1:] if int(row.split(",")[0]) != frame_number(images[-1])]
    (tmp_path / "joints.csv").write_text("\n".join(kept) + "\n")
    records = predict_images(ur5_keypoint_run.run_dir, images, tmp_path / "out", joints=tmp_path / "joints.csv")
    assert source.sample.robot == "ur5"
    readings = read_joint_readings(tmp_path / "joints.csv", 6)
    lifted = [r for r in records if r["mode"] == "joint readings (rigid fit)"]
    assert lifted, [r["notes"] for r in records]
    for r in lifted:
        assert np.allclose(r["q"], readings[r["frame"]]) and r["q_source"] == "joint readings"
        assert np.asarray(r["T_camera_base"]).shape == (4, 4)
    last = records[-1]
    assert last["mode"] not in ("joint readings (rigid fit)", "pnp+joints")
    assert any("no joint readings" in n for n in last["notes"])
    saved = json.loads((tmp_path / "out" / f"{images[0].stem}.json").read_text())
    assert saved["mode"] == records[0]["mode"]
    # the joints keep the robot's geometry: FK(q) moved by T_camera_base
    from armsight.labeler.kinematics import RobotModel
    from armsight.labeler.robots import robot_spec
    from armsight.labeler.transforms import transform_points

    kin = RobotModel(robot_spec("ur5"))
    for r in lifted:
        fk = transform_points(np.asarray(r["T_camera_base"]), kin.fk(np.asarray(r["q"])).joints_base_m)
        assert np.allclose(fk, r["joints_camera_m"], atol=1e-6)
    pnp = predict_images(ur5_keypoint_run.run_dir, images[:2], tmp_path / "pnp", joints=tmp_path / "joints.csv",
                         readings="pnp")
    assert {r["mode"] for r in pnp} <= {"pnp+joints", "network", "kinematic fit"}


def test_predict_with_readings_of_one_fixed_camera_fits_one_pose(ur5_keypoint_run, sim_ur5_dataset, tmp_path,
                                                                 monkeypatch):
    import re

    from armsight.estimator.inference import recording_pose
    from armsight.estimator.inference.silhouette import MIN_IOU, STEP, mask_targets, mean_iou, spread_frames
    from armsight.labeler.render import RobotRenderer
    from armsight.labeler.transforms import pose_error

    session = next(p for p in (sim_ur5_dataset.parent / "ur5").iterdir() if (p / "joints.csv").is_file())
    images = sorted((session / "rgb").glob("*.png"))[:8]
    truth = np.array(json.loads((sim_ur5_dataset.parent / "ur5" / "truth.json").read_text())["T_camera_base"])
    joints = session / "joints.csv"
    real_with_silhouette, step = recording_pose.with_silhouette, {}

    def spy(pose, kin, frames, camera, masks, **options):       # what the alignment was given, and its start
        step.update(start=pose.T_camera_base, kin=kin, qs=[f.q for f in frames], camera=camera, masks=masks,
                    scale=options.get("scale", STEP["scale"]), gate=options.get("min_iou", MIN_IOU))
        return real_with_silhouette(pose, kin, frames, camera, masks, **options)

    monkeypatch.setattr(recording_pose, "with_silhouette", spy)
    one = predict_images(ur5_keypoint_run.run_dir, images, tmp_path / "rec", joints=joints, readings="recording")
    assert {r["mode"] for r in one} == {"joint readings (recording pose)"}
    T = np.asarray(one[0]["T_camera_base"])
    assert all(np.allclose(r["T_camera_base"], T) for r in one)
    # this run's gate was not chosen on validation recordings: no bound, and the notes say it is unknown
    from armsight.estimator.inference.silhouette import UNKNOWN_NOTE
    assert not any("that overlapped their masks" in n for r in one for n in r["notes"])
    assert all(UNKNOWN_NOTE in r["notes"] for r in one)
    # the alignment to the masks: re-measured here, the pose kept overlaps them no worse than its start, the
    # IoUs the notes report are those of the start and of the T_camera_base kept, and the pose moved only if
    # the IoU rose to the gate (the run's: MIN_IOU, none was chosen)
    before, after = map(float, re.search(r"mask IoU ([0-9.]+) -> ([0-9.]+)", one[0]["notes"][0]).groups())
    kin, qs = step["kin"], step["qs"]
    picked = spread_frames(len(qs), STEP["max_frames"])
    small, targets = mask_targets(step["camera"], [step["masks"][i] for i in picked], step["scale"])
    renderer = RobotRenderer(kin, small, mesh_set=STEP["mesh_set"])
    try:
        geometries = [kin.fk(np.asarray(qs[i], float), STEP["mesh_set"]).T_base_geometries for i in picked]
        iou_start, iou_kept = (mean_iou(renderer, pose, geometries, targets) for pose in (step["start"], T))
    finally:
        renderer.close()
    assert iou_kept >= iou_start - 1e-9
    assert abs(before - iou_start) <= 6e-4 and abs(after - iou_kept) <= 6e-4      # the notes round to 0.001
    if np.allclose(T, step["start"]):
        assert after == before
    else:
        assert after > before and after >= step["gate"] - 6e-4
    # the frames agree on one pose better than each frame alone: the keypoint fit the alignment starts from
    # (this toy model's masks are too poor to test the alignment against the truth: the true pose overlaps
    # them at ~0.28, and on some machines the search ends 61 cm off at IoU 0.67; tests/estimator/
    # test_silhouette.py tests it on known masks, docs/benchmarks.md on the shipped models)
    monkeypatch.setattr(recording_pose, "with_silhouette", lambda pose, *args, **kwargs: pose)
    fitted = predict_images(ur5_keypoint_run.run_dir, images, tmp_path / "fit", joints=joints, readings="recording")
    assert np.allclose(fitted[0]["T_camera_base"], step["start"])        # the alignment's start is this fit
    each = predict_images(ur5_keypoint_run.run_dir, images, tmp_path / "each", joints=joints)
    err_fit = pose_error(np.asarray(fitted[0]["T_camera_base"]), truth)[0]
    err_each = np.median([pose_error(np.asarray(r["T_camera_base"]), truth)[0] for r in each])
    print(f"recording pose {err_fit * 100:.1f} cm (aligned: {pose_error(T, truth)[0] * 100:.1f} cm), "
          f"per image {err_each * 100:.1f} cm")
    assert err_fit < 0.10 and err_fit < err_each
    with pytest.raises(InputError, match="needs joints"):
        predict_images(ur5_keypoint_run.run_dir, images, tmp_path / "nope", readings="recording")


def test_predict_fixed_camera_without_readings_fits_one_base_and_one_type(ur5_keypoint_run, sim_ur5_dataset,
                                                                          tmp_path):
    """``--fixed-camera``: every image gets the same robot and T_camera_base, its joints FK at its own fitted q;
    with --joints it is what --readings recording does."""
    from armsight.labeler.kinematics import RobotModel
    from armsight.labeler.robots import robot_spec
    from armsight.labeler.transforms import transform_points

    session = next(p for p in (sim_ur5_dataset.parent / "ur5").iterdir() if (p / "joints.csv").is_file())
    images = sorted((session / "rgb").glob("*.png"))[:6]
    fixed = predict_images(ur5_keypoint_run.run_dir, images, tmp_path / "fixed", fixed_camera=True)
    modes = {r["mode"] for r in fixed}
    assert modes == {"kinematic fit (fixed camera)"}, "\n".join(n for r in fixed for n in r["notes"])
    assert len({r["robot"] for r in fixed}) == 1
    T = np.asarray(fixed[0]["T_camera_base"])
    assert all(np.allclose(r["T_camera_base"], T) for r in fixed)
    kin = RobotModel(robot_spec(fixed[0]["robot"]))
    for r in fixed:
        assert r["q_source"] == "kinematic fit"
        fk = transform_points(T, kin.fk(np.asarray(r["q"])).joints_base_m)
        assert np.allclose(fk, r["joints_camera_m"], atol=1e-6)
        assert any("one T_camera_base and one type" in n for n in r["notes"])
    with_readings = predict_images(ur5_keypoint_run.run_dir, images[:3], tmp_path / "with", fixed_camera=True,
                                   joints=session / "joints.csv")
    assert {r["mode"] for r in with_readings} == {"joint readings (recording pose)"}
    with pytest.raises(InputError, match="no_fit"):
        predict_images(ur5_keypoint_run.run_dir, images, tmp_path / "nope", fixed_camera=True, fit=False)


def test_evaluate_reports_the_fixed_camera_as_its_own_protocol(ur5_keypoint_run, sim_ur5_dataset, tmp_path):
    from armsight.estimator.evaluation.evaluate import EvaluateConfig, evaluate_run

    m = evaluate_run(EvaluateConfig(str(ur5_keypoint_run.run_dir), [str(sim_ur5_dataset)], str(tmp_path / "r"),
                                    overlays=0, timing_repeats=1, silhouette=False))
    fixed = m["pipeline"]["fixed_camera"]
    poses = fixed["recording_poses"]
    assert {p["recording"] for p in poses} == {r["recording"] for r in m["per_recording"]}
    assert all(p["ok"] and np.isfinite(p["base_error_cm"]) and p["robot"] == "ur5" for p in poses)
    assert fixed["recording_pose_errors"]["type_correct"] == len(poses)
    # one type per recording: every image of it scored with the recording's type
    assert fixed["type_accuracy"] in (0.0, 1.0) or len(poses) > 1
    assert fixed["across_recordings"]["model"]["joint_error_median_cm"]["median"] > 0
    text = (tmp_path / "r" / "report.md").read_text()
    assert "## Image only, one fixed camera" in text
    # the per-image headline is not the fixed camera's
    assert m["pipeline"]["kinematic_fit"]["modes"].get("fixed camera (shared base)") is None


def _scale_spy(monkeypatch) -> list[float]:
    """Record the render scale of every silhouette search, each cut short (the scale is what is checked)."""
    from armsight.estimator.inference import silhouette

    scales, refine = [], silhouette.refine_by_silhouette

    def spy(*args, **kwargs):
        scales.append(kwargs.get("scale", 0.5))
        return refine(*args, **{**kwargs, "max_evaluations": 5, "coarse_evaluations": 5})

    monkeypatch.setattr(silhouette, "refine_by_silhouette", spy)
    return scales


def test_predict_full_resolution_renders_the_recordings_silhouette_step_at_the_cameras_size(
        ur5_keypoint_run, sim_ur5_dataset, tmp_path, monkeypatch):
    session = next(p for p in (sim_ur5_dataset.parent / "ur5").iterdir() if (p / "joints.csv").is_file())
    images = sorted((session / "rgb").glob("*.png"))[:4]
    scales = _scale_spy(monkeypatch)
    predict_images(ur5_keypoint_run.run_dir, images, tmp_path / "half", joints=session / "joints.csv",
                   readings="recording")
    predict_images(ur5_keypoint_run.run_dir, images, tmp_path / "full", joints=session / "joints.csv",
                   readings="recording", full_resolution=True)
    assert scales == [0.5, 1.0]
    with pytest.raises(InputError, match="readings recording"):
        predict_images(ur5_keypoint_run.run_dir, images, tmp_path / "nope", joints=session / "joints.csv",
                       full_resolution=True)


def test_a_known_robot_rescales_every_depth_by_the_reach_ratio():
    from armsight.estimator.inference.pipeline import as_robot, network_keypoints
    from armsight.estimator.networks.keypoint_model import KeypointNetConfig

    torch.manual_seed(0)
    cfg = KeypointNetConfig(["ur5", "iiwa"], {"ur5": [f"j{i}" for i in range(6)], "iiwa": [f"j{i}" for i in range(7)]},
                            {"ur5": 0.85, "iiwa": 0.5}, 96, 80, width=8)
    model = KeypointEstimator(cfg).eval()
    camera = CameraIntrinsics(192, 160, 200.0, 200.0, 95.5, 79.5)
    image = (np.random.default_rng(0).uniform(0, 255, (160, 192, 3))).astype(np.uint8)
    net = network_keypoints(model, image, camera, refine=True)
    other = "iiwa" if net.robot == "ur5" else "ur5"
    known = network_keypoints(model, image, camera, refine=True, robot=other)
    ratio = cfg.reach_m[other] / cfg.reach_m[net.robot]
    assert known.robot == other and known.dof == cfg.dof(other)
    assert np.allclose(known.used.depths_m, net.used.depths_m * ratio)
    assert np.allclose(known.first.depths_m, net.first.depths_m * ratio)
    assert np.allclose(known.used.keypoints_px, net.used.keypoints_px)      # the pixels are the network's
    assert any("given as" in n for n in known.notes)
    assert as_robot(net, net.robot, cfg) is net
    with pytest.raises(ValueError, match="ur10"):
        as_robot(net, "ur10", cfg)


def test_predict_refuses_a_robot_the_model_does_not_know(ur5_keypoint_run, sim_ur5_dataset, tmp_path):
    session = next(p for p in (sim_ur5_dataset.parent / "ur5").iterdir() if (p / "joints.csv").is_file())
    images = sorted((session / "rgb").glob("*.png"))[:1]
    with pytest.raises(InputError, match="iiwa"):
        predict_images(ur5_keypoint_run.run_dir, images, tmp_path / "out", robot="iiwa")
    assert not (tmp_path / "out").exists()
    given = predict_images(ur5_keypoint_run.run_dir, images, tmp_path / "given", robot="ur5", fit=False)
    plain = predict_images(ur5_keypoint_run.run_dir, images, tmp_path / "plain", fit=False)
    assert np.allclose(given[0]["joints_camera_m"], plain[0]["joints_camera_m"])


def test_the_pipeline_mask_and_type_come_from_both_stages(sim_ur5_dataset):
    from armsight.estimator.data.datasets import image_contexts
    from armsight.estimator.inference.pipeline import network_keypoints
    from armsight.estimator.workflows.shipped_model import BASE_MODEL

    torch.set_num_threads(1)
    model, _ = load_run(BASE_MODEL)
    data = load_datasets([sim_ur5_dataset])
    contexts = image_contexts(data)
    for i in range(0, 30, 10):
        it = data.items[i]
        rgb, truth = it.dataset.load_rgb(it.sample), it.dataset.load_mask(it.sample)
        net = network_keypoints(model, rgb, contexts[i].camera, refine=True)
        assert net.stages == 2 and net.mask_prob is net.used.mask_prob
        u0, v0, w, h = net.used.box_px
        outside = np.ones(truth.shape, bool)
        outside[max(v0, 0):v0 + h, max(u0, 0):u0 + w] = False
        assert np.array_equal(net.mask_prob[outside], net.first.mask_prob[outside])
        mean = (net.first.type_probabilities + net.used.type_probabilities) / 2
        assert np.allclose(net.type_probabilities, mean) and net.robot == model.config.robots[int(mean.argmax())]
        assert not np.array_equal(net.mask_prob[~outside], net.first.mask_prob[~outside])   # the crop's own
        one = network_keypoints(model, rgb, contexts[i].camera, refine=False)
        assert one.mask_prob is one.first.mask_prob
        assert np.array_equal(one.type_probabilities, one.first.type_probabilities)
    # whether the crop's mask is the better one is measured, not asserted: benchmarks/crop_mask.py (on this
    # simulated session, 1 m from a big robot, it is worse; on the corpus's held-out recordings better)


def test_evaluate_without_the_silhouette_step_keeps_the_recording_pose_and_says_so(ur5_keypoint_run,
                                                                                   sim_ur5_dataset, tmp_path,
                                                                                   monkeypatch):
    """``EvaluateConfig.silhouette=False`` (the sweep's runs off Table II) skips only the masks' alignment."""
    from armsight.estimator.evaluation.evaluate import EvaluateConfig, evaluate_run

    searches = _scale_spy(monkeypatch)      # whether the step ran is what is checked: its searches cut short
    runs, counts = {}, {}
    for on in (True, False):
        runs[on] = evaluate_run(EvaluateConfig(str(ur5_keypoint_run.run_dir), [str(sim_ur5_dataset)],
                                               str(tmp_path / f"report_{on}"), overlays=0, timing_repeats=1,
                                               silhouette=on))["pipeline"]
        counts[on] = len(searches)
    off, on = runs[False], runs[True]
    assert counts[True] > 0 and counts[False] == counts[True]         # no search without the step
    assert off["silhouette"] is False and on["silhouette"] is True
    assert off["with_joint_readings_silhouette"] is None
    poses = on["with_joint_readings_silhouette"]["recording_poses"]
    assert poses and all("silhouette_kept" in p for p in poses if p["ok"])
    # the fit to the keypoints is the same with or without the step after it
    rec = [r["with_joint_readings_recording"]["across_recordings"]["model"]["joint_error_median_cm"]["median"]
           for r in (off, on)]
    assert np.isfinite(rec[0]) and rec[0] == pytest.approx(rec[1], rel=1e-6)


def test_evaluate_renders_the_silhouette_step_at_the_scale_asked(ur5_keypoint_run, sim_ur5_dataset, tmp_path,
                                                                 monkeypatch):
    from armsight.estimator.evaluation.evaluate import EvaluateConfig, evaluate_run

    scales = _scale_spy(monkeypatch)
    m = evaluate_run(EvaluateConfig(str(ur5_keypoint_run.run_dir), [str(sim_ur5_dataset)], str(tmp_path / "r"),
                                    overlays=0, timing_repeats=1, silhouette_scale=1.0))["pipeline"]
    assert scales and set(scales) == {1.0} and m["silhouette_scale"] == 1.0
    assert m["with_joint_readings_silhouette"]["recording_poses"]
