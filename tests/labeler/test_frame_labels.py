"""Occlusion from measured depth, joint visibility, and the labeller against a simulation's truth and against an
oracle that shares none of its code (URDF chain in numpy, open3d ray casting, the distortion polynomial)."""

from __future__ import annotations

import json
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import pytest
import trimesh

from armsight.labeler.camera import CameraIntrinsics, project_points
from armsight.labeler.dataset import read_dataset
from armsight.labeler.frame_labels import label_frame
from armsight.labeler.labelling import LabelConfig, label_sessions, unique_session_names
from armsight.labeler.render import RobotRenderer
from armsight.labeler.robots import robot_spec
from armsight.labeler.transforms import invert, look_at, transform_points
from tests.conftest import truth_T_camera_base

CAM = CameraIntrinsics(512, 424, 365.0, 365.0, 256.0, 212.0)


def test_occluder_in_measured_depth_removes_exactly_its_pixels(ur5_model):
    T_camera_base = invert(look_at([1.4, 0.9, 0.9], [0.0, 0.0, 0.35]))
    q = np.array([0.2, -1.0, 1.2, -0.6, 1.4, 0.0])
    fk = ur5_model.fk(q)
    rr = RobotRenderer(ur5_model, CAM)
    depth_r, mask_r = rr.render(T_camera_base, fk.T_base_geometries)
    rr.close()
    joints_px = project_points(CAM, transform_points(T_camera_base, fk.joints_base_m))
    # the measured depth sees the robot (plus noise) on a wall 3 m away, and a hand 25 cm in front of joint 2
    rng = np.random.default_rng(0)
    measured = np.where(mask_r, depth_r + rng.normal(0, 0.003, depth_r.shape), 3.0).astype(np.float32)
    u, v = np.round(joints_px[2]).astype(int)
    occluder = np.zeros_like(mask_r)
    occluder[v - 12:v + 12, u - 12:u + 12] = True
    measured[occluder] = depth_r[v, u] - 0.25
    # a few pixels with no reading inside the robot keep the rendered mask
    measured[mask_r & ~occluder] = np.where(rng.random((mask_r & ~occluder).sum()) < 0.05, 0,
                                            measured[mask_r & ~occluder])
    lab = label_frame(CAM, T_camera_base, fk.joints_base_m, depth_r, mask_r, measured)
    assert np.array_equal(lab.mask, mask_r & ~occluder)
    assert lab.occluded_pixels == (mask_r & occluder).sum() > 0
    assert lab.joint_visibility[2] == "occluded"
    others = [vis for i, vis in enumerate(lab.joint_visibility) if i != 2
              and np.abs(joints_px[i] - joints_px[2]).max() > 16]
    assert others and all(vis == "visible" for vis in others)
    assert lab.occlusion_checked
    # a depth image with no reading at all: the rendered mask stands and every in-frame joint is visible
    lab0 = label_frame(CAM, T_camera_base, fk.joints_base_m, depth_r, mask_r, np.zeros_like(measured))
    assert np.array_equal(lab0.mask, mask_r) and set(lab0.joint_visibility) == {"visible"}
    assert lab0.occlusion_checked


def test_joint_out_of_frame_and_behind_camera(ur5_model):
    fk = ur5_model.fk(np.zeros(6))
    # camera looking at the base from close by: the far wrist leaves the image
    T_camera_base = invert(look_at([0.0, -0.6, 0.1], [0.0, 0.0, 0.09]))
    depth = np.zeros((CAM.height, CAM.width), np.float32)
    lab = label_frame(CAM, T_camera_base, fk.joints_base_m, depth, depth > 0, None)
    assert lab.joint_visibility[0] == "unknown" and not lab.occlusion_checked   # no depth image
    assert "out_of_frame" in lab.joint_visibility
    # camera between base and wrist, looking at the base: the wrist is behind it
    T_back = invert(look_at([0.4, 0.0, 0.09], [0.0, 0.0, 0.09], up=(0, 0, 1)))
    lab2 = label_frame(CAM, T_back, fk.joints_base_m, depth, depth > 0, None)
    behind = transform_points(T_back, fk.joints_base_m)[:, 2] <= 0
    assert behind.any()
    assert all(lab2.joint_visibility[i] == "out_of_frame" for i in np.flatnonzero(behind))
    assert all(np.isnan(lab2.joints_px[i]).all() for i in np.flatnonzero(behind))


@pytest.fixture(scope="module")
def labelled_sim_ur5(sim_ur5, tmp_path_factory):
    """The simulated UR5 session labelled with its true calibration: (dataset folder, LabelStats)."""
    out = tmp_path_factory.mktemp("labelled") / "dataset"
    stats = label_sessions([sim_ur5 / "session"], [truth_T_camera_base(sim_ur5)], out, LabelConfig(workers=1))
    return out, stats


def test_labeller_reproduces_simulation_truth(sim_ur5, labelled_sim_ur5):
    """The labeller with the true calibration matches truth.json: masks IoU >= 0.99 on pixels no occluder
    covers, joints and base within 1 mm."""
    out, stats = labelled_sim_ur5
    truth = json.loads((sim_ur5 / "truth.json").read_text())
    ds = read_dataset(out)
    assert stats.frames == len(ds.samples) == len(truth["frames"]) == 6
    assert ds.meta["robots"]["ur5"]["joints"][0] == "shoulder_pan_joint"
    for s, t in zip(ds.samples, truth["frames"]):
        true_mask = cv2.imread(str(sim_ur5 / t["mask"]), cv2.IMREAD_UNCHANGED) > 0
        full = cv2.imread(str(sim_ur5 / t["full_mask"]), cv2.IMREAD_UNCHANGED) > 0
        not_occluded = ~(full & ~true_mask)  # pixels where nothing stands in front of the robot
        mask = ds.load_mask(s)
        if true_mask.sum() > 500:
            union = ((mask | true_mask) & not_occluded).sum()
            assert (mask & true_mask).sum() / union >= 0.99
        np.testing.assert_allclose(s.joints_camera_m, t["joints_camera_m"], atol=1e-3)
        np.testing.assert_allclose(s.base_camera_m, t["base_camera_m"], atol=1e-3)
        assert len(s.joint_visibility) == 6 and (out / s.rgb).is_file() and (out / s.depth).is_file()


def test_two_sessions_into_one_dataset_with_workers(sim_ur5, tmp_path):
    T = truth_T_camera_base(sim_ur5)
    out = tmp_path / "ds"
    stats = label_sessions([sim_ur5 / "session", sim_ur5 / "session"], [T, T], out,
                           LabelConfig(workers=2, chunk_frames=2), progress=lambda d, t: None)
    ds = read_dataset(out)
    assert stats.frames == 12 and len({s.id for s in ds.samples}) == 12
    assert len(ds.meta["sessions"]) == 2
    # samples in session then frame order, whatever order the chunks finished in
    assert [(s.session, s.frame) for s in ds.samples] == [(n, f) for n in ds.meta["sessions"] for f in range(6)]



def test_sessions_sharing_a_folder_name_are_all_named_by_their_recording(sim_ur5, tmp_path):
    """``simulate --recordings 2`` folders: every sample id names its recording, the first one's too."""
    paths = []
    for k in range(2):
        dst = tmp_path / f"recording_{k:03d}" / "session"
        shutil.copytree(sim_ur5 / "session", dst)
        paths.append(dst)
    T = truth_T_camera_base(sim_ur5)
    label_sessions(paths, [T, T], tmp_path / "ds", LabelConfig(workers=1))
    ds = read_dataset(tmp_path / "ds")
    assert list(ds.meta["sessions"]) == ["recording_000-session", "recording_001-session"]
    assert {s.id.split("/")[0] for s in ds.samples} == {s.session for s in ds.samples} == set(ds.meta["sessions"])
    assert all((tmp_path / "ds" / s.rgb).parts[-2] == s.session for s in ds.samples)


@pytest.mark.parametrize("paths, names", [
    (["/d/a/session"], ["session"]),                                           # one session: its folder name
    (["/d/a/s1", "/d/b/s2"], ["s1", "s2"]),                                   # distinct names stay as they are
    (["/d/rec_0/session", "/d/rec_1/session", "/d/other"], ["rec_0-session", "rec_1-session", "other"]),
    (["/a/r/s", "/b/r/s", "/c/q/s"], ["a-r-s", "b-r-s", "q-s"]),               # each its own shortest suffix
    (["/x/session", "/y/x/session"], ["x-session", "y-x-session"]),            # one path a suffix of the other
    (["/d/a/session", "/d/a/session"], ["session", "session-2"]),              # the same folder twice
])
def test_unique_session_names_use_the_shortest_distinguishing_suffix(paths, names):
    assert unique_session_names([Path(p) for p in paths]) == names

# ---------------------------------------------------------------- an independent oracle for the labels
# The simulator and the labeller share RobotModel (Pinocchio) and the renderer, so matching truth.json only
# shows that the calibration went through. This oracle reads the URDF XML itself, chains 4x4 transforms in
# numpy, casts rays against the visual meshes with open3d and projects with the distortion polynomial written
# out here.

def _origin(element) -> np.ndarray:
    """4x4 transform of a URDF <origin xyz rpy> (URDF rpy: R = Rz(yaw) Ry(pitch) Rx(roll)); identity if absent."""
    T = np.eye(4)
    if element is None:
        return T
    x, y, z = (float(v) for v in element.get("xyz", "0 0 0").split())
    r, p, w = (float(v) for v in element.get("rpy", "0 0 0").split())
    Rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    Ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    Rz = np.array([[np.cos(w), -np.sin(w), 0], [np.sin(w), np.cos(w), 0], [0, 0, 1]])
    T[:3, :3] = Rz @ Ry @ Rx
    T[:3, 3] = [x, y, z]
    return T


def _axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """4x4 rotation by ``angle`` about the unit ``axis`` (Rodrigues)."""
    k = axis / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
    return T


def urdf_oracle(urdf: Path, q: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(joint origins (n, 3) in the root link's frame, in file order of the moving joints; link -> T_root_link)
    for joint values ``q`` in that order."""
    root = ET.parse(urdf).getroot()
    joints = root.findall("joint")
    moving = [j for j in joints if j.get("type") in ("revolute", "continuous", "prismatic")]
    assert len(moving) == len(q)
    values = {j.get("name"): float(v) for j, v in zip(moving, q)}
    child_of = {j.find("child").get("link"): j for j in joints}
    links: dict[str, np.ndarray] = {}
    origins: dict[str, np.ndarray] = {}

    def T_root(link: str) -> np.ndarray:
        if link not in links:
            if link not in child_of:
                links[link] = np.eye(4)
            else:
                j = child_of[link]
                T_joint = T_root(j.find("parent").get("link")) @ _origin(j.find("origin"))
                origins[j.get("name")] = T_joint[:3, 3]
                if j.get("name") in values:
                    assert j.get("type") != "prismatic"
                    axis = np.array([float(v) for v in j.find("axis").get("xyz").split()])
                    T_joint = T_joint @ _axis_rotation(axis, values[j.get("name")])
                links[link] = T_joint
        return links[link]

    for link in root.findall("link"):
        T_root(link.get("name"))
    return np.array([origins[j.get("name")] for j in moving]), links


def urdf_visual_meshes(urdf: Path, links: dict[str, np.ndarray]) -> list[trimesh.Trimesh]:
    """Every <visual> mesh of the URDF posed in the root frame (package:// paths looked up above the URDF)."""
    parts = []
    for link in ET.parse(urdf).getroot().findall("link"):
        for visual in link.findall("visual"):
            mesh = visual.find("geometry/mesh")
            assert mesh is not None, "the oracle knows mesh visuals only"
            rel = mesh.get("filename").removeprefix("package://")
            path = next(p / rel for p in Path(urdf).parents if (p / rel).is_file())
            part = trimesh.load(str(path), force="mesh")
            scale = np.diag([*(float(v) for v in mesh.get("scale", "1 1 1").split()), 1.0])
            part.apply_transform(links[link.get("name")] @ _origin(visual.find("origin")) @ scale)
            parts.append(part)
    return parts


def distort_project(K: np.ndarray, dist: np.ndarray, points_camera: np.ndarray) -> np.ndarray:
    """Pixels of camera-frame points through OpenCV's five-coefficient model, written out."""
    k1, k2, p1, p2, k3 = dist
    x, y = points_camera[:, 0] / points_camera[:, 2], points_camera[:, 1] / points_camera[:, 2]
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([K[0, 0] * xd + K[0, 2], K[1, 1] * yd + K[1, 2]], axis=1)


def raycast_depth(K: np.ndarray, dist: np.ndarray, size: tuple[int, int], parts: list[trimesh.Trimesh]
                  ) -> np.ndarray:
    """z depth (m, 0 = miss) of every pixel centre's ray against ``parts`` (camera frame), open3d."""
    w, h = size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    uv = np.stack([u.ravel(), v.ravel()], 1)
    xd, yd = (uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1]
    k1, k2, p1, p2, k3 = dist
    x, y = xd.copy(), yd.copy()
    for _ in range(200):      # fixed point of the distortion polynomial (it contracts for a camera this mild)
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
        x = (xd - 2 * p1 * x * y - p2 * (r2 + 2 * x * x)) / radial
        y = (yd - p1 * (r2 + 2 * y * y) - 2 * p2 * x * y) / radial
    xy = np.stack([x, y], 1)
    assert np.abs(distort_project(K, dist, np.concatenate([xy, np.ones((len(xy), 1))], 1)) - uv).max() < 1e-6
    scene = o3d.t.geometry.RaycastingScene()
    for p in parts:
        scene.add_triangles(np.asarray(p.vertices, np.float32), np.asarray(p.faces, np.uint32))
    rays = np.concatenate([np.zeros((len(xy), 3)), xy, np.ones((len(xy), 1))], 1).astype(np.float32)
    t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().reshape(h, w)
    return np.where(np.isfinite(t), t, 0.0)   # the ray's z is 1: t is the depth


def test_labels_match_an_independent_urdf_raycast_oracle(sim_ur5, labelled_sim_ur5):
    """Joints (camera frame) within 1e-6 m and pixels within 1e-4 px of the URDF chain, the base at
    T_camera_base, out_of_frame exactly where the oracle's pixel leaves the image, and on every frame a mask
    with IoU >= 0.98 against the ray-cast silhouette less the pixels the measured depth puts more than 3 cm in
    front of it (the labeller's occlusion rule, applied to the oracle's depth)."""
    out, _ = labelled_sim_ur5
    ds = read_dataset(out)
    session = json.loads((sim_ur5 / "session" / "session.json").read_text())
    cam = session["camera"]
    K = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1.0]])
    dist = np.array(cam["distortion"], float)
    assert np.any(dist != 0)                                   # the Kinect preset: distortion is exercised
    urdf = robot_spec(session["robot"]).urdf                   # only the file's location comes from armsight
    T = truth_T_camera_base(sim_ur5)
    rows = np.genfromtxt(sim_ur5 / "session" / "joints.csv", delimiter=",", names=True)
    q_of = {int(r["frame"]): np.array([r[f"q{i}"] for i in range(6)]) for r in rows}
    ious, worst_joint_m, worst_px = [], 0.0, 0.0
    for s in ds.samples:
        joints_base, links = urdf_oracle(urdf, q_of[s.frame])
        joints_cam = joints_base @ T[:3, :3].T + T[:3, 3]
        worst_joint_m = max(worst_joint_m, float(np.abs(np.array(s.joints_camera_m) - joints_cam).max()))
        np.testing.assert_allclose(s.base_camera_m, T[:3, 3], atol=1e-9)
        px = distort_project(K, dist, joints_cam)
        inside = (joints_cam[:, 2] > 0) & (px[:, 0] >= -0.5) & (px[:, 0] < cam["width"] - 0.5) \
            & (px[:, 1] >= -0.5) & (px[:, 1] < cam["height"] - 0.5)
        assert [vis == "out_of_frame" for vis in s.joint_visibility] == (~inside).tolist()
        labelled_px = np.array([[np.nan if v is None else v for v in row] for row in s.joints_px], float)
        front = joints_cam[:, 2] > 0
        worst_px = max(worst_px, float(np.abs(labelled_px[front] - px[front]).max()))
        np.testing.assert_allclose(s.base_px, distort_project(K, dist, T[None, :3, 3])[0], atol=1e-4)

        parts = [p.copy().apply_transform(T) for p in urdf_visual_meshes(urdf, links)]
        depth = raycast_depth(K, dist, (cam["width"], cam["height"]), parts)
        measured = cv2.imread(str(sim_ur5 / "session" / "depth" / f"{s.frame:06d}.png"), cv2.IMREAD_UNCHANGED)
        measured = measured.astype(np.float64) * session.get("depth_unit_m", 0.001)
        occluded = (depth > 0) & (measured > 0) & (measured < depth - 0.03)
        expected = (depth > 0) & ~occluded
        mask = ds.load_mask(s)
        assert expected.sum() > 500
        ious.append((mask & expected).sum() / (mask | expected).sum())
    measured = f"worst joint {worst_joint_m:.2e} m, worst pixel {worst_px:.2e} px, mask IoU {np.round(ious, 4)}"
    assert worst_joint_m < 1e-6 and worst_px < 1e-4, measured          # measured: 2e-16 m, 9e-14 px
    assert min(ious) >= 0.98, measured   # measured: min 0.9946 (the renderer resamples silhouettes, nearest)
