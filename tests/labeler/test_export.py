"""COCO and DREAM export on a small hand-made dataset (known masks and keypoints, no rendering)."""

from __future__ import annotations

import filecmp
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from pycocotools.coco import COCO

from armsight.labeler.dataset import Sample, read_dataset, write_dataset_files, write_mask
from armsight.labeler.errors import InputError
from armsight.labeler.export import FORMATS, export_dataset
from armsight.labeler.export.coco import export_coco
from armsight.labeler.export.dream import export_dream

W, H = 40, 30
JOINTS = {"armA": ["j1", "j2", "j3"], "armB": ["k1", "k2"]}
V_COCO = {"visible": 2, "occluded": 1, "out_of_frame": 0}


def _masks() -> dict[str, np.ndarray]:
    rect = np.zeros((H, W), bool)
    rect[5:15, 8:30] = True
    two = np.zeros((H, W), bool)
    two[2:6, 1:5] = True
    two[20:28, 25:39] = True
    ring = np.zeros((H, W), np.uint8)
    cv2.circle(ring, (20, 15), 10, 1, thickness=3)
    return {"rect": rect, "two": two, "ring": ring.astype(bool), "empty": np.zeros((H, W), bool)}


def _sample(name: str, robot: str, n: int, px, vis, base_px, base_vis) -> Sample:
    return Sample(id=f"s/{name}", robot=robot, rgb=f"rgb/s/{name}.png", depth=None, mask=f"mask/s/{name}.png",
                  q=[0.1 * (i + 1) for i in range(n)],
                  joints_camera_m=[[0.01 * i, -0.02 * i, 1.0 + 0.1 * i] for i in range(n)],
                  base_camera_m=[0.05, 0.25, 1.5], joints_px=px, joint_visibility=vis, session="s", frame=0,
                  base_px=base_px, base_visibility=base_vis)


@pytest.fixture
def dataset_dir(tmp_path: Path) -> Path:
    root = tmp_path / "ds"
    masks = _masks()
    samples = [
        _sample("rect", "armA", 3, [[10.0, 6.5], [20.25, 10.0], [29.0, 14.0]],
                ["visible", "occluded", "visible"], [12.0, 13.0], "visible"),
        _sample("two", "armA", 3, [[2.0, 3.0], None, [-5.0, 40.0]],
                ["visible", "out_of_frame", "out_of_frame"], [30.0, 25.0], "occluded"),
        _sample("ring", "armB", 2, [[15.5, 7.0], [25.0, 20.0]],
                ["occluded", "visible"], None, "out_of_frame"),
        _sample("empty", "armB", 2, [[3.0, 4.0], [13.0, 9.0]],
                ["occluded", "occluded"], [8.0, 2.0], "occluded"),
    ]
    for s in samples:
        name = s.id.split("/")[1]
        write_mask(root / s.mask, masks[name])
        (root / s.rgb).parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(root / s.rgb), np.full((H, W, 3), 40 * len(name), np.uint8))
    meta = {"robots": {r: {"joints": j} for r, j in JOINTS.items()},
            "camera": {"width": W, "height": H, "fx": 50.0, "fy": 50.0, "cx": 19.5, "cy": 14.5,
                       "distortion": [0.0] * 5}}
    write_dataset_files(root, meta, samples)
    return root


def _expected_keypoints(s: Sample) -> list[float]:
    flat = []
    for px, vis in zip([s.base_px] + s.joints_px, [s.base_visibility] + s.joint_visibility):
        v = V_COCO[vis] if px is not None else 0
        flat += [px[0], px[1], v] if v else [0.0, 0.0, 0]
    return flat


def test_coco_round_trip(dataset_dir: Path, tmp_path: Path) -> None:
    out = export_dataset(dataset_dir, "coco", tmp_path / "coco.json")
    coco = COCO(str(out))
    ds = read_dataset(dataset_dir)
    assert len(coco.getImgIds()) == len(ds.samples) == len(coco.getAnnIds())
    cats = {c["name"]: c for c in coco.loadCats(coco.getCatIds())}
    assert cats["armA"]["keypoints"] == ["base", "j1", "j2", "j3"]
    assert cats["armA"]["skeleton"] == [[1, 2], [2, 3], [3, 4]]
    assert cats["armB"]["supercategory"] == "robot"
    for img_id, s in zip(sorted(coco.getImgIds()), ds.samples):
        img = coco.loadImgs(img_id)[0]
        assert (img["file_name"], img["width"], img["height"]) == (s.rgb, W, H)
        (ann,) = coco.loadAnns(coco.getAnnIds(imgIds=img_id))
        assert ann["category_id"] == cats[s.robot]["id"] and ann["iscrowd"] == 0
        mask = ds.load_mask(s)
        np.testing.assert_array_equal(coco.annToMask(ann).astype(bool), mask)
        assert ann["area"] == int(mask.sum())
        assert ann["keypoints"] == pytest.approx(_expected_keypoints(s))
        assert ann["num_keypoints"] == sum(1 for v in ann["keypoints"][2::3] if v > 0)
        np.testing.assert_allclose(ann["keypoints_camera_m"], [s.base_camera_m] + s.joints_camera_m)
        assert ann["q"] == pytest.approx(s.q)
        if mask.any():
            ys, xs = np.nonzero(mask)
            bbox = [xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1]
            assert ann["bbox"] == pytest.approx(bbox)
    empty = coco.loadAnns(coco.getAnnIds(imgIds=4))[0]
    assert empty["area"] == 0 and empty["bbox"] == pytest.approx([3.0, 2.0, 10.0, 7.0])
    info = json.loads(out.read_text())["info"]
    assert info["camera"]["fx"] == 50.0 and Path(info["source_dataset"]) == dataset_dir.resolve()


def test_dream_export(dataset_dir: Path, tmp_path: Path) -> None:
    out = export_dataset(dataset_dir, "dream", tmp_path / "dream")
    ds = read_dataset(dataset_dir)
    cam = json.loads((out / "_camera_settings.json").read_text())["camera_settings"][0]
    assert cam["intrinsic_settings"]["fx"] == 50.0 and cam["captured_image_size"] == {"width": W, "height": H}
    assert cam["horizontal_fov"] == pytest.approx(np.degrees(2 * np.arctan(W / 100.0)))
    objects = json.loads((out / "_object_settings.json").read_text())
    assert objects["exported_object_classes"] == ["armA", "armB"]
    for n, s in enumerate(ds.samples):
        frame = json.loads((out / f"{n:06d}.json").read_text())
        # no distortion: the images as labelled (no resampling), the projections as labelled
        assert filecmp.cmp(out / f"{n:06d}.rgb.png", ds.image_path(s.rgb), shallow=False)
        assert filecmp.cmp(out / f"{n:06d}.cs.png", ds.image_path(s.mask), shallow=False)
        np.testing.assert_array_equal(cv2.imread(str(out / f"{n:06d}.cs.png"), cv2.IMREAD_UNCHANGED) > 127,
                                      ds.load_mask(s))
        (obj,) = frame["objects"]
        assert obj["class"] == s.robot
        assert [k["name"] for k in obj["keypoints"]] == ["base"] + JOINTS[s.robot]
        assert obj["location"] == pytest.approx([100 * c for c in s.base_camera_m])
        for kp, xyz in zip(obj["keypoints"], [s.base_camera_m] + s.joints_camera_m):
            assert kp["location"] == pytest.approx([100 * c for c in xyz])
        for kp, px in zip(obj["keypoints"], [s.base_px] + s.joints_px):
            assert kp["projected_location"] == (px if px is not None else [-999.99, -999.99])
        assert obj["visibility"] == int("visible" in [s.base_visibility] + s.joint_visibility)
        assert [j["position"] for j in frame["sim_state"]["joints"]] == pytest.approx(s.q)
        assert frame["armsight"]["joint_visibility"] == s.joint_visibility
    assert frame["objects"][0]["visibility"] == 0  # the all-occluded sample


def test_existing_output_refused(dataset_dir: Path, tmp_path: Path) -> None:
    ds = read_dataset(dataset_dir)
    coco_out, dream_out = tmp_path / "c.json", tmp_path / "d"
    coco_out.write_text("keep")
    dream_out.mkdir()
    with pytest.raises(InputError):
        export_coco(ds, coco_out)
    with pytest.raises(InputError):
        export_dream(ds, dream_out)
    assert coco_out.read_text() == "keep" and not any(dream_out.iterdir())
    export_coco(ds, coco_out, overwrite=True)
    export_dream(ds, dream_out, overwrite=True)
    assert json.loads(coco_out.read_text())["annotations"] and (dream_out / "000000.json").is_file()


def test_unknown_format(dataset_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="coco, dream"):
        export_dataset(dataset_dir, "yolo", tmp_path / "x")
    assert FORMATS == ("coco", "dream") and not (tmp_path / "x").exists()


def test_unlisted_robot_is_input_error(dataset_dir: Path, tmp_path: Path) -> None:
    meta = json.loads((dataset_dir / "dataset.json").read_text())
    del meta["robots"]["armB"]
    (dataset_dir / "dataset.json").write_text(json.dumps(meta))
    with pytest.raises(InputError, match="armB"):
        export_dataset(dataset_dir, "coco", tmp_path / "c.json")
    assert not (tmp_path / "c.json").exists()


# --- DREAM export of a camera with lens distortion (Kinect v2 preset) -------------------------------------

KINECT_JOINTS = ["mid", "corner", "top_edge", "behind", "occl", "near_corner"]
DISK_BGR = (0, 0, 255)
DISK_R = 4


def _ray(camera, u: float, v: float, z: float = 1.5) -> list[float]:
    """The 3D point (camera frame, m) at depth z whose pinhole projection K @ X / z is (u, v)."""
    return [(u - camera.cx) / camera.fx * z, (v - camera.cy) / camera.fy * z, z]


def _raw_ray(camera, u: float, v: float, z: float = 1.5) -> list[float]:
    """The 3D point at depth z that the distorted camera images at raw pixel (u, v)."""
    xy = cv2.undistortPoints(np.array([[[u, v]]], float), camera.K, camera.dist, None, None, None,
                             (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)).reshape(2)
    return [xy[0] * z, xy[1] * z, z]


@pytest.fixture
def kinect_dir(tmp_path: Path) -> Path:
    """One Kinect-v2 frame: base and six joints placed where undistortion matters, a disk of mask and of
    colour drawn around each in-frame point at its distorted (raw) projection."""
    from armsight.labeler.camera import in_image, preset, project_points

    cam = preset("kinect_v2")
    assert cam.has_distortion
    points = [_ray(cam, 300, 250),             # base, near the centre
              _ray(cam, 120, 330),              # mid: in frame both ways
              _raw_ray(cam, 6, 6),              # corner: in the raw image, off the undistorted one
              _ray(cam, 256, 0),                # top edge: on the undistorted image, off the raw one
              [0.1, 0.1, -1.0],                 # behind the camera
              _ray(cam, 400, 100),              # occluded
              _ray(cam, 20, 20)]                # near the corner: in frame both ways, ~14 px displaced
    xyz = np.array(points)
    px = project_points(cam, xyz)
    inside = in_image(cam, px) & (xyz[:, 2] > 0)
    vis = ["visible" if ok else "out_of_frame" for ok in inside]
    vis[5] = "occluded"
    assert vis == ["visible", "visible", "visible", "out_of_frame", "out_of_frame", "occluded", "visible"]
    mask = np.zeros((cam.height, cam.width), np.uint8)
    u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    rgb = np.stack([u % 256, v % 256, (u + v) % 256], axis=2).astype(np.uint8)
    for (pu, pv), ok in zip(px, inside):
        if ok:
            centre = (int(round(pu)), int(round(pv)))
            cv2.circle(mask, centre, DISK_R, 1, thickness=-1)
            cv2.circle(rgb, centre, DISK_R, DISK_BGR, thickness=-1)
    root = tmp_path / "kinect"
    uv = [None if np.isnan(p[0]) else [float(c) for c in p] for p in px]
    sample = Sample(id="k/0", robot="armK", rgb="rgb/k/0.png", depth=None, mask="mask/k/0.png",
                    q=[0.1] * 6, joints_camera_m=[list(map(float, p)) for p in xyz[1:]],
                    base_camera_m=list(map(float, xyz[0])), joints_px=uv[1:], joint_visibility=vis[1:],
                    session="k", frame=0, base_px=uv[0], base_visibility=vis[0])
    write_mask(root / sample.mask, mask.astype(bool))
    (root / sample.rgb).parent.mkdir(parents=True)
    cv2.imwrite(str(root / sample.rgb), rgb)
    write_dataset_files(root, {"robots": {"armK": {"joints": KINECT_JOINTS}}, "camera": cam.to_json()}, [sample])
    return root


def _pinhole_deviation_px(folder: Path) -> tuple[float, list[dict]]:
    """Read a DREAM folder as DREAM's loaders do (K from ``intrinsic_settings``; per frame ``objects[0]``
    ``keypoints`` ``location`` and ``projected_location``); the largest |projected_location - K @ location / z|
    (px, either axis) over keypoints in front of the camera, and the frames."""
    cam = json.loads((folder / "_camera_settings.json").read_text())["camera_settings"][0]
    k = cam["intrinsic_settings"]
    K = np.array([[k["fx"], 0.0, k["cx"]], [0.0, k["fy"], k["cy"]], [0.0, 0.0, 1.0]])
    worst, frames = 0.0, []
    for path in sorted(folder.glob("[0-9]*.json")):
        frames.append(json.loads(path.read_text()))
        for kp in frames[-1]["objects"][0]["keypoints"]:
            xyz = np.array(kp["location"], float)
            if xyz[2] <= 0:
                assert kp["projected_location"] == [-999.99, -999.99]
                continue
            uv = (K @ xyz)[:2] / xyz[2]
            worst = max(worst, float(np.abs(uv - np.array(kp["projected_location"])).max()))
    return worst, frames


def test_dream_undistorts_distorted_camera(kinect_dir: Path, tmp_path: Path) -> None:
    from armsight.labeler.camera import preset

    cam = preset("kinect_v2")
    out = export_dataset(kinect_dir, "dream", tmp_path / "dream")           # undistort is the default
    settings = json.loads((out / "_camera_settings.json").read_text())["camera_settings"][0]
    k = settings["intrinsic_settings"]
    assert (k["fx"], k["fy"], k["cx"], k["cy"]) == (cam.fx, cam.fy, cam.cx, cam.cy)    # K_new = K
    assert settings["captured_image_size"] == {"width": cam.width, "height": cam.height}
    assert settings["armsight"]["distortion"] == [0.0] * 5 and settings["armsight"]["undistorted"] is True
    assert settings["armsight"]["source_camera"]["distortion"] == list(cam.distortion)
    worst, (frame,) = _pinhole_deviation_px(out)
    assert worst < 0.01
    kps = frame["objects"][0]["keypoints"]
    assert [kp["name"] for kp in kps] == ["base"] + KINECT_JOINTS
    assert [kp["visibility"] for kp in kps] == ["visible", "visible", "out_of_frame", "out_of_frame",
                                               "out_of_frame", "occluded", "visible"]
    assert frame["objects"][0]["visibility"] == 1
    mask = cv2.imread(str(out / "000000.cs.png"), cv2.IMREAD_UNCHANGED)
    rgb = cv2.imread(str(out / "000000.rgb.png"), cv2.IMREAD_COLOR)
    assert mask.shape == (cam.height, cam.width) and set(np.unique(mask)) <= {0, 255}      # nearest
    dist = cv2.distanceTransform((mask <= 127).astype(np.uint8), cv2.DIST_L2, 5)
    for kp in kps:
        u, v = kp["projected_location"]
        on_image = -0.5 <= u < cam.width - 0.5 and -0.5 <= v < cam.height - 0.5
        assert on_image == (kp["visibility"] != "out_of_frame") or kp["name"] == "top_edge"  # no source data
        if kp["visibility"] != "out_of_frame":
            iu, iv = int(round(u)), int(round(v))
            assert dist[iv, iu] <= 2.0, kp["name"]                      # on (or by) the undistorted mask
            assert tuple(rgb[iv, iu]) == DISK_BGR, kp["name"]           # and the disk of colour
    by_name = {kp["name"]: kp for kp in kps}
    assert by_name["top_edge"]["projected_location"] == pytest.approx([256.0, 0.0])   # on the image, no data
    assert mask[0, 250:263].max() == 0                          # (the thin border band has no source)
    u, v = by_name["corner"]["projected_location"]
    assert u < -0.5 and v < -0.5
    source = json.loads((kinect_dir / "samples.jsonl").read_text())
    assert frame["armsight"]["joints_px"] == source["joints_px"]        # the source sample, as labelled


def test_dream_keep_distortion(kinect_dir: Path, tmp_path: Path) -> None:
    out = export_dataset(kinect_dir, "dream", tmp_path / "raw", undistort=False)
    worst, (frame,) = _pinhole_deviation_px(out)
    assert worst > 5.0                                      # the near-corner joint is ~14 px off the pinhole
    ds = read_dataset(kinect_dir)
    (s,) = ds.samples
    assert filecmp.cmp(out / "000000.rgb.png", ds.image_path(s.rgb), shallow=False)
    assert filecmp.cmp(out / "000000.cs.png", ds.image_path(s.mask), shallow=False)
    kps = frame["objects"][0]["keypoints"]
    assert [kp["projected_location"] for kp in kps] == [s.base_px] + [p or [-999.99, -999.99] for p in s.joints_px]
    assert [kp["visibility"] for kp in kps] == [s.base_visibility] + s.joint_visibility
    settings = json.loads((out / "_camera_settings.json").read_text())["camera_settings"][0]
    assert settings["armsight"]["distortion"] == list(ds.meta["camera"]["distortion"])
    # the undistorted export moves that joint onto its pinhole projection; the raw mask is not there
    u, v = kps[-1]["location"][:2] / np.float64(kps[-1]["location"][2])
    K = ds.meta["camera"]
    iu, iv = int(round(K["fx"] * u + K["cx"])), int(round(K["fy"] * v + K["cy"]))
    assert not ds.load_mask(s)[iv, iu]
