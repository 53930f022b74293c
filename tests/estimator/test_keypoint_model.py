"""KeypointNet: pixel conventions, camera-independent depth terms, shapes and ONNX, a tiny overfit, losses."""

from __future__ import annotations

import math
import warnings

import cv2
import numpy as np
import pytest
import torch

from armsight.estimator.networks.heatmaps import KeypointOutput, peak_window, soft_argmax_2d
from armsight.estimator.networks.keypoint_losses import TERMS, heatmap_target_log, keypoint_loss
from armsight.estimator.networks.keypoint_model import (
    KeypointNet,
    KeypointNetConfig,
    backproject,
    camera_for_input,
    depths_from_output,
    keypoints_3d,
    log_gamma_from_depth,
    project,
    relative_depth_from_depths,
    robot_pool,
)
from armsight.labeler.camera import CameraIntrinsics

ROBOTS = {"ur5": (6, 0.85), "iiwa": (7, 0.80)}


def config(size=(256, 212), **kwargs) -> KeypointNetConfig:
    return KeypointNetConfig(list(ROBOTS), {r: [f"j{i}" for i in range(n)] for r, (n, _) in ROBOTS.items()},
                             {r: reach for r, (_, reach) in ROBOTS.items()}, *size, **kwargs)


def K_matrix(fx, fy, cx, cy, dtype=torch.float64) -> torch.Tensor:
    return torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=dtype)


def robot_points(rng, n=8, z_base=2.5, reach=0.85) -> torch.Tensor:
    """(1, n, 3) a base in front of the camera and joints within reach of it (m)."""
    base = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3), z_base])
    joints = base + rng.uniform(-reach, reach, size=(n - 1, 3)) * 0.6
    return torch.tensor(np.vstack([base, joints]))[None]


# ---------------------------------------------------------------------------------------------- 2D

@pytest.mark.parametrize("stride", [2, 4, 8])
def test_soft_argmax_of_a_one_cell_peak_is_that_cells_centre(stride):
    logits = torch.full((1, 1, 9, 11), -50.0)
    logits[0, 0, 3, 7] = 50.0                                      # row i = 3, column j = 7
    uv, confidence = soft_argmax_2d(logits, stride)
    expected = torch.tensor([stride * 7 + (stride - 1) / 2, stride * 3 + (stride - 1) / 2])
    assert torch.allclose(uv[0, 0], expected, atol=1e-4)
    assert confidence[0, 0] > 0.999


def test_soft_argmax_finds_a_sub_pixel_peak():
    rng = np.random.default_rng(0)
    stride, h, w = 4, 20, 24
    # cell (i, j) centred on input pixel (s*j + (s-1)/2, s*i + (s-1)/2), written out independently here
    centres_u = torch.arange(w, dtype=torch.float64) * stride + (stride - 1) / 2
    centres_v = torch.arange(h, dtype=torch.float64) * stride + (stride - 1) / 2
    truth = torch.tensor(rng.uniform([30.0, 25.0], [60.0, 50.0], size=(5, 2)))   # px, away from the border
    sigma_px = 1.0 * stride                                        # a Gaussian log-peak, one cell wide
    logits = -((centres_u[None, None, :] - truth[:, 0, None, None]) ** 2
               + (centres_v[None, :, None] - truth[:, 1, None, None]) ** 2) / (2 * sigma_px ** 2)
    uv, _ = soft_argmax_2d(logits[None], stride)
    assert (uv[0] - truth).abs().max() < 0.05


def test_windowed_soft_argmax_ignores_mass_far_from_the_peak():
    """An unsure heatmap: a clear peak plus a faint floor over every cell. The whole-heatmap expectation is
    pulled towards the heatmap's centre; the window around the peak is not, and keeps sub-cell precision."""
    stride, h, w = 4, 40, 50
    centres_u = torch.arange(w, dtype=torch.float64) * stride + (stride - 1) / 2
    centres_v = torch.arange(h, dtype=torch.float64) * stride + (stride - 1) / 2
    truth = torch.tensor([[21.3, 17.8]])
    logits = -((centres_u[None, None, :] - truth[:, 0, None, None]) ** 2
               + (centres_v[None, :, None] - truth[:, 1, None, None]) ** 2) / (2 * stride ** 2)
    floor = torch.log(torch.exp(logits).sum() * 0.3 / (h * w))    # 30 % of the mass spread evenly
    logits = torch.logaddexp(logits, floor)
    whole, p_whole = soft_argmax_2d(logits[None], stride)
    local, p_local = soft_argmax_2d(logits[None], stride, window_cells=2)
    assert (whole[0] - truth).abs().max() > 10.0                   # pulled ~30 % of the way to (100, 80)
    assert (local[0] - truth).abs().max() < 0.5
    assert torch.allclose(p_whole, p_local)                        # confidence: the whole softmax's peak


def test_peak_window_is_the_cells_around_the_argmax():
    logits = torch.zeros((1, 2, 6, 7))
    logits[0, 0, 0, 0] = 5.0                                       # a corner: the window is clipped
    logits[0, 1, 3, 4] = 5.0
    window = peak_window(logits, 1)
    assert window[0, 0].sum() == 4 and window[0, 0, :2, :2].all()
    assert window[0, 1].sum() == 9 and window[0, 1, 2:5, 3:6].all()


def test_the_network_decodes_the_whole_heatmap_in_training_and_the_window_at_inference():
    cfg = KeypointNetConfig(["ur5"], {"ur5": [f"j{i}" for i in range(6)]}, {"ur5": 0.85}, input_width=64,
                            input_height=48, width=8)
    net = KeypointNet(cfg)
    image = torch.rand(1, 3, 48, 64)
    net.train()
    trained = net(image)
    net.eval()
    inferred = net(image)
    logits = inferred.heatmap_logits
    assert torch.allclose(trained.keypoints_px, soft_argmax_2d(trained.heatmap_logits, cfg.stride)[0])
    assert torch.allclose(inferred.keypoints_px, soft_argmax_2d(logits, cfg.stride, cfg.keypoint_window_cells)[0])
    with pytest.raises(ValueError, match="keypoint_window_cells"):
        KeypointNetConfig(["ur5"], cfg.joint_names, cfg.reach_m, keypoint_window_cells=-1)


# ---------------------------------------------------------------------------------------------- geometry

def test_backproject_inverts_the_pinhole_projection():
    rng = np.random.default_rng(1)
    points = torch.tensor(rng.uniform([-1, -1, 0.5], [1, 1, 5], size=(2, 10, 3)))
    K = torch.stack([K_matrix(365.0, 362.0, 255.7, 211.2), K_matrix(600.0, 610.0, 320.1, 239.4)])
    uv = project(points, K)
    assert torch.allclose(backproject(uv, points[..., 2], K), points, atol=1e-12)


@pytest.mark.parametrize("input_size", [(256, 212), (128, 106), (200, 150)])
def test_camera_for_input_projects_to_the_resized_images_pixels(input_size):
    """A blob drawn at a projected sub-pixel point, the image resized (area averaging): its centroid is
    where camera_for_input projects the point."""
    camera = CameraIntrinsics(512, 424, 365.0, 365.0, 254.3, 209.8)
    point = torch.tensor([[[0.11, -0.07, 1.9]]], dtype=torch.float64)
    uv = project(point, torch.tensor(camera.K))[0, 0].numpy()
    u, v = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
    image = np.exp(-((u - uv[0]) ** 2 + (v - uv[1]) ** 2) / (2 * 6.0 ** 2))
    small = cv2.resize(image, input_size, interpolation=cv2.INTER_AREA)
    us, vs = np.meshgrid(np.arange(input_size[0]), np.arange(input_size[1]))
    centroid = np.array([(small * us).sum(), (small * vs).sum()]) / small.sum()
    resized = camera_for_input(camera, input_size)
    assert (resized.width, resized.height) == input_size
    uv_small = project(point, torch.tensor(resized.K))[0, 0].numpy()
    assert np.abs(uv_small - centroid).max() < 0.02


def test_depth_terms_decode_back_exactly():
    rng = np.random.default_rng(2)
    points = torch.cat([robot_points(rng, z_base=z) for z in (1.2, 3.7)])
    K = torch.stack([K_matrix(365.0, 363.0, 127.5, 105.5), K_matrix(180.0, 190.0, 64.0, 52.0)])
    reach = torch.tensor([0.85, 0.80], dtype=torch.float64)
    out = _output_from_truth(points, K, reach, n_types=2, size=(256, 212))
    assert torch.allclose(depths_from_output(out, K[:, 0, 0], K[:, 1, 1], reach), points[..., 2], atol=1e-12)
    assert torch.allclose(keypoints_3d(out, K, reach), points, atol=1e-12)
    assert torch.all(out.relative_depth[:, 0] == 0)


def test_depth_terms_are_invariant_where_the_image_is():
    """Zoom (f -> c f) with the robot pushed back along the optical axis (z -> z + (c - 1) z_base): the
    base's pixel, log_gamma and the relative depths are unchanged exactly, and the image is exactly the
    original camera's image of the robot with its depth extent (z_k - z_base) divided by c, i.e. the same
    image up to perspective, which vanishes as (z_k - z_base) / z_base -> 0. The decoded base depth scales by
    c. The same robot at the same depth seen with c times the focal length looks c times larger: log_gamma
    drops by log c."""
    rng = np.random.default_rng(3)
    reach, c = torch.tensor([0.85], dtype=torch.float64), 1.7
    points = robot_points(rng, z_base=2.5)
    K1, K2 = K_matrix(300.0, 310.0, 127.5, 105.5)[None], K_matrix(300.0 * c, 310.0 * c, 127.5, 105.5)[None]
    push = torch.tensor([0.0, 0.0, (c - 1) * points[0, 0, 2].item()], dtype=torch.float64)
    pushed = points + push                                          # rigid translation along the axis
    a = _output_from_truth(points, K1, reach, 1, (256, 212))
    b = _output_from_truth(pushed, K2, reach, 1, (256, 212))
    assert torch.allclose(a.keypoints_px[:, 0], b.keypoints_px[:, 0], atol=1e-9)
    assert torch.allclose(a.log_gamma, b.log_gamma, atol=1e-12)
    assert torch.allclose(a.relative_depth, b.relative_depth, atol=1e-12)
    squashed = points.clone()
    squashed[..., 2] = points[:, :1, 2] + (points[..., 2] - points[:, :1, 2]) / c
    assert torch.allclose(b.keypoints_px, project(squashed, K1), atol=1e-9)
    assert (b.keypoints_px - a.keypoints_px).norm(dim=-1).max() > 0.1   # perspective does differ
    decoded = depths_from_output(b, K2[:, 0, 0], K2[:, 1, 1], reach)
    assert torch.allclose(decoded, pushed[..., 2], atol=1e-12)
    assert torch.allclose(decoded[:, 0], c * points[:, 0, 2], atol=1e-12)
    zoomed = _output_from_truth(points, K2, reach, 1, (256, 212))
    assert torch.allclose(zoomed.log_gamma, a.log_gamma - math.log(c), atol=1e-12)


def _output_from_truth(points: torch.Tensor, K: torch.Tensor, reach: torch.Tensor, n_types: int,
                       size: tuple[int, int], type_index: torch.Tensor | None = None) -> KeypointOutput:
    """The output a perfect network gives (targets encoded): logits of +-30 for mask/type, heatmaps unused."""
    b, k = points.shape[:2]
    type_index = torch.zeros(b, dtype=torch.long) if type_index is None else type_index
    type_logits = torch.full((b, n_types), -30.0, dtype=points.dtype)
    type_logits[torch.arange(b), type_index] = 30.0
    return KeypointOutput(
        heatmap_logits=torch.zeros(b, k, 1, 1, dtype=points.dtype), keypoints_px=project(points, K),
        confidence=torch.ones(b, k, dtype=points.dtype), visibility_logits=torch.full((b, k), 30.0),
        mask_logits=torch.zeros(b, size[1], size[0], dtype=points.dtype), type_logits=type_logits,
        log_gamma=log_gamma_from_depth(points[:, 0, 2], K[:, 0, 0], K[:, 1, 1], reach),
        relative_depth=relative_depth_from_depths(points[..., 2], reach))


# ---------------------------------------------------------------------------------------------- network

@pytest.mark.parametrize("size", [(256, 212), (128, 106)])
def test_forward_shapes_with_padded_robots(size):
    torch.manual_seed(0)
    cfg = config(size)
    assert cfg.n_keypoints == 8                                   # base + iiwa's 7; ur5 uses the first 7
    assert cfg.keypoint_present("ur5").tolist() == [True] * 7 + [False]
    model = KeypointNet(cfg).eval()
    with torch.no_grad():
        out = model(torch.rand(2, 3, size[1], size[0]))
    w, h = cfg.heatmap_size
    assert out.heatmap_logits.shape == (2, 8, h, w)
    assert out.keypoints_px.shape == (2, 8, 2) and out.confidence.shape == (2, 8)
    assert out.visibility_logits.shape == (2, 8) and out.relative_depth.shape == (2, 8)
    assert out.mask_logits.shape == (2, size[1], size[0])
    assert out.type_logits.shape == (2, 2) and out.log_gamma.shape == (2,)
    assert all(torch.isfinite(t).all() for t in out)
    assert torch.all(out.relative_depth[:, 0] == 0)
    assert torch.all(out.keypoints_px >= 0) and torch.all(out.keypoints_px[..., 0] <= size[0])
    K = K_matrix(180.0, 180.0, size[0] / 2, size[1] / 2, torch.float32).expand(2, 3, 3)
    points = keypoints_3d(out, K, cfg.reach_of_types(torch.tensor([0, 1])))
    assert points.shape == (2, 8, 3) and torch.isfinite(points).all()


def test_robot_pool_reads_the_masked_region_and_its_area():
    torch.manual_seed(0)
    features = torch.rand(2, 5, 12, 16)
    mask_logits = torch.full((2, 1, 12, 16), -30.0)
    mask_logits[:, :, 3:7, 4:12] = 30.0                              # 4 x 8 cells
    pooled, log_area = robot_pool(features, mask_logits, stride=4)
    assert torch.allclose(pooled, features[:, :, 3:7, 4:12].mean(dim=(2, 3)), atol=1e-4)
    assert torch.allclose(log_area, torch.log(torch.tensor(32 * 16 / 1000.0 + 1e-2)).expand(2, 1), atol=1e-4)
    outside = features.clone()
    outside[:, :, :3] = 100.0                                         # what lies outside the robot is ignored
    assert torch.allclose(robot_pool(outside, mask_logits, 4)[0], pooled, atol=1e-4)


def test_global_terms_do_not_train_the_mask():
    torch.manual_seed(0)
    model = KeypointNet(config((64, 53))).train()
    out = model(torch.rand(2, 3, 53, 64))
    (out.type_logits.sum() + out.log_gamma.sum()).backward()
    assert model.mask_head.weight.grad is None or torch.all(model.mask_head.weight.grad == 0)
    assert model.global_head[0].weight.grad.abs().sum() > 0


def test_a_config_saved_before_the_robot_pool_loads_as_the_image_pool():
    old = {k: v for k, v in config((64, 53)).to_json().items() if k != "pool"}
    cfg = KeypointNetConfig.from_json(old)
    assert cfg.pool == "image"
    assert KeypointNet(cfg).global_head[0].in_features == 8 * cfg.width
    assert KeypointNetConfig.from_json(config((64, 53)).to_json()).pool == "robot"
    with pytest.raises(ValueError, match="pool"):
        config((64, 53), pool="max")


def test_batch_items_are_independent():
    torch.manual_seed(0)
    model = KeypointNet(config((64, 53))).train()
    x = torch.rand(3, 3, 53, 64)
    with torch.no_grad():
        whole, alone = model(x), model(x[:1])
    for a, b in zip(whole, alone):
        assert torch.allclose(a[:1], b, atol=1e-5)


def test_onnx_export_matches_torch(tmp_path):
    ort = pytest.importorskip("onnxruntime")
    torch.manual_seed(0)
    model = KeypointNet(config((128, 106))).eval()
    x = torch.rand(1, 3, 106, 128)
    path = tmp_path / "keypoint_net.onnx"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")              # the TorchScript exporter's deprecation notices
        torch.onnx.export(model, (x,), str(path), input_names=["image"],
                          output_names=list(KeypointOutput._fields), opset_version=18, dynamo=False)
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = session.run(None, {"image": x.numpy()})
    with torch.no_grad():
        want = model(x)
    for name, a, b in zip(KeypointOutput._fields, got, want):
        assert np.allclose(a, b.numpy(), atol=1e-3), name


def test_tiny_overfit_reaches_two_pixels():
    """4 noise images with one coloured disk per keypoint: 2D error below 1 px after 200 Adam steps."""
    torch.manual_seed(0)
    rng = np.random.default_rng(4)
    size, n_images = 64, 4
    cfg = KeypointNetConfig(["toy"], {"toy": ["j0", "j1"]}, {"toy": 0.5}, size, size, stride=4, width=8)
    truth = torch.tensor(rng.uniform(8, size - 9, size=(n_images, 3, 2)), dtype=torch.float32)
    images = torch.tensor(rng.uniform(0, 0.3, size=(n_images, 3, size, size)), dtype=torch.float32)
    v, u = torch.meshgrid(torch.arange(size), torch.arange(size), indexing="ij")
    for i in range(n_images):
        for k in range(3):                                          # keypoint k: a disk in channel k
            disk = ((u - truth[i, k, 0]) ** 2 + (v - truth[i, k, 1]) ** 2) <= 3.0 ** 2
            images[i, k][disk] = 1.0
    model = KeypointNet(cfg).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    for _ in range(200):
        out = model(images)
        loss = (out.keypoints_px - truth).abs().mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        error_px = (model.eval()(images).keypoints_px - truth).norm(dim=-1)
    assert error_px.mean() < 1.0, error_px                          # reached: ~0.12 px


# ---------------------------------------------------------------------------------------------- losses

def _loss_case():
    rng = np.random.default_rng(5)
    points = torch.cat([robot_points(rng, z_base=z) for z in (1.5, 2.8)]).float()
    K = torch.stack([K_matrix(180.0, 181.0, 63.5, 52.5), K_matrix(150.0, 150.0, 64.0, 53.0)]).float()
    reach = torch.tensor([0.85, 0.80])
    size = (128, 106)
    mask = torch.tensor(rng.random((2, size[1], size[0])) > 0.7)
    type_index = torch.tensor([0, 1])
    valid = torch.ones(2, 8, dtype=torch.bool)
    valid[0, 7] = False                                              # ur5: padding
    valid[1, 3] = False                                              # out of frame
    present = valid.clone()
    present[1, 3] = True
    targets = {"keypoints_px": project(points, K), "keypoint_valid": valid, "keypoint_present": present,
               "points_camera_m": points, "K_input": K, "mask": mask, "type": type_index, "reach_m": reach}
    out = _output_from_truth(points, K, reach, 2, size, type_index)._replace(
        mask_logits=torch.where(mask, 30.0, -30.0), visibility_logits=torch.where(valid, 30.0, -30.0),
        heatmap_logits=heatmap_target_log(targets["keypoints_px"], (27, 32), 4))
    return out, targets


def test_every_loss_term_is_zero_at_the_truth_and_positive_off_it():
    out, targets = _loss_case()
    terms = keypoint_loss(out, targets)
    assert set(terms) == set(TERMS) | {"total"}
    for name in TERMS:
        assert terms[name] < 1e-5, name
    wrong = {
        "heatmap": out._replace(heatmap_logits=torch.roll(out.heatmap_logits, 2, dims=-1)),
        "keypoints_2d": out._replace(keypoints_px=out.keypoints_px + 2.0),
        "root_depth": out._replace(log_gamma=out.log_gamma + 0.1),
        "relative_depth": out._replace(relative_depth=out.relative_depth + 0.1),
        "visibility": out._replace(visibility_logits=-out.visibility_logits),
        "mask": out._replace(mask_logits=-out.mask_logits),
        "type": out._replace(type_logits=-out.type_logits),
    }
    for name, bad in wrong.items():
        perturbed = keypoint_loss(bad, targets)
        assert perturbed[name] > 1e-3, name
        assert perturbed["total"] > terms["total"], name
    # 2D, depth errors also show in 3D after back-projection
    for name in ("keypoints_2d", "root_depth", "relative_depth"):
        assert keypoint_loss(wrong[name], targets)["points_3d"] > 1e-3, name


def test_invalid_keypoints_do_not_contribute():
    out, targets = _loss_case()
    base = keypoint_loss(out, targets)
    uv = out.keypoints_px.clone()
    uv[0, 7] += 50.0                                                 # padding
    uv[1, 3] += 50.0                                                 # out of frame
    relative = out.relative_depth.clone()
    relative[0, 7] += 1.0                                            # padding has no depth either
    changed = keypoint_loss(out._replace(keypoints_px=uv, relative_depth=relative), targets)
    for name in TERMS:
        assert torch.allclose(changed[name], base[name], atol=1e-7), name
    relative[1, 3] += 1.0                                            # out of frame still has a depth
    assert keypoint_loss(out._replace(relative_depth=relative), targets)["relative_depth"] > 1e-3
