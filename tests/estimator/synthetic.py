"""Tiny labelled datasets made from arrays (no rendering): a stick-figure 'robot' whose drawing encodes its
joints, written with labeler.dataset's writer. For tests that need tensors, not realism."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from armsight.labeler.dataset import Sample, write_dataset_files, write_mask

COLOURS = {"ur5": (60, 140, 230), "ur3": (90, 170, 240), "ur10": (40, 110, 200), "iiwa": (240, 130, 30)}


def camera_json(width: int, height: int) -> dict:
    f = 365.0 * width / 512.0
    return {"width": width, "height": height, "fx": f, "fy": f, "cx": (width - 1) / 2, "cy": (height - 1) / 2,
            "distortion": [0.0] * 5}


def write_synthetic_dataset(out: Path, robots: dict[str, int] | None = None, frames_per_robot: int = 12,
                            size: tuple[int, int] = (64, 53), seed: int = 0, recordings: int = 1,
                            camera_model: str | None = None, source: str | None = None) -> Path:
    """``robots``: name -> joint count. Joints: a random chain from a base ~1.6 m in front of the camera.

    ``recordings`` > 1 deals each robot's frames round-robin into sessions ``<robot>_rec<k>``; with
    ``camera_model`` or ``source`` dataset.json gets ``sessions`` with that camera model and source path
    (``source/<session>``), as the labeller and the corpus simulator write them."""
    robots = robots or {"ur5": 6}
    rng = np.random.default_rng(seed)
    w, h = size
    cam = camera_json(w, h)
    K = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1]])
    for sub in ("rgb", "mask"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    samples = []
    for robot, n in robots.items():
        for k in range(frames_per_robot):
            base = np.array([rng.uniform(-0.2, 0.2), rng.uniform(0.1, 0.3), rng.uniform(1.4, 1.8)])
            steps = rng.normal(0, 1, (n, 3)) * [0.12, 0.12, 0.05] + [0.0, -0.1, 0.0]
            joints = base + np.cumsum(steps, axis=0)
            pts = np.vstack([base, joints])
            uv = (pts @ K.T)[:, :2] / pts[:, 2:3]
            image = np.full((h, w, 3), rng.integers(60, 200, 3), np.uint8)
            image = np.clip(image + rng.normal(0, 6, image.shape), 0, 255).astype(np.uint8)
            mask = np.zeros((h, w), np.uint8)
            for a, b in zip(uv[:-1], uv[1:]):
                pa, pb = tuple(int(round(x)) for x in a), tuple(int(round(x)) for x in b)
                cv2.line(image, pa, pb, COLOURS.get(robot, (200, 200, 200)), 3)
                cv2.line(mask, pa, pb, 1, 3)
            session = robot if recordings == 1 else f"{robot}_rec{k % recordings}"
            name = f"{robot}_{k:06d}.png"
            cv2.imwrite(str(out / "rgb" / name), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
            write_mask(out / "mask" / name, mask > 0)
            samples.append(Sample(id=f"{session}/{k:06d}", robot=robot, rgb=f"rgb/{name}", depth=None,
                                  mask=f"mask/{name}", q=[0.0] * n, joints_camera_m=joints.tolist(),
                                  base_camera_m=base.tolist(), joints_px=uv[1:].tolist(),
                                  joint_visibility=["visible"] * n, session=session, frame=k, base_px=uv[0].tolist()))
    meta = {"robots": {r: {"joints": [f"{r}_joint_{i}" for i in range(n)], "dof": n} for r, n in robots.items()},
            "camera": cam}
    if camera_model or source:
        meta["sessions"] = {s.session: {k: v for k, v in (("camera_model", camera_model),
                                                          ("source", source and f"{source}/{s.session}")) if v}
                            for s in samples}
    write_dataset_files(out, meta, samples)
    return out
