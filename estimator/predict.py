"""``armsight predict RUN_DIR IMAGE_OR_DIR --out DIR``: per image a JSON of the four outputs and an overlay.

Per image ``NAME``: ``NAME.json`` (robot type and probabilities, joints and base in the camera frame (m),
their pixels with the camera used, mask fraction), ``NAME_mask.png`` (8-bit, 255 robot, at the image's
size) and ``NAME_overlay.png`` (mask tinted, predicted joints red circles, base magenta). Joints are the
predicted robot's own (its joint count).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import torch

from labeler.camera import CameraIntrinsics
from labeler.dataset import atomic_folder
from labeler.errors import InputError

from .checkpoint import load_run
from .data import WarnOnce, image_tensor, warn_sizes
from .report import draw_overlay, project_to_image, write_png
from .train import resolve_device

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")


def list_images(inputs: list[Path]) -> list[Path]:
    """Image files of the arguments: files as given, folders' images (not recursive) in name order."""
    images: list[Path] = []
    for p in map(Path, inputs):
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES and q.is_file())
            if not found:
                raise InputError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in the folder", path=p)
            images += found
        elif p.is_file():
            images.append(p)
        else:
            raise InputError("no such image or folder", path=p)
    names = [q.stem for q in images]
    if len(set(names)) != len(names):
        raise InputError("two images share a name; outputs would collide")
    return images


def read_image_rgb(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise InputError("cannot read image", path=path)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def _px(uv) -> list | None:
    return [float(uv[0]), float(uv[1])] if np.all(np.isfinite(uv)) else None


@torch.no_grad()
def predict_images(run: str | Path, inputs: list[Path], out: str | Path, camera: CameraIntrinsics | None = None,
                   overwrite: bool = False, device: str = "auto", warn=None, progress=None) -> list[dict]:
    """Run the model on every image; writes ``out`` atomically and returns the per-image records."""
    warn_once = WarnOnce(warn)
    out = Path(out)
    if out.exists() and not overwrite:
        raise InputError("output folder already exists (use --overwrite to replace it)", path=out)
    dev = resolve_device(device)
    model, meta = load_run(run, dev)
    images = list_images(inputs)
    camera = camera or CameraIntrinsics.from_json(meta["camera"])
    cfg = model.config
    size = (cfg.input_width, cfg.input_height)
    records = []
    with atomic_folder(out, overwrite=overwrite) as tmp:
        for k, path in enumerate(images):
            rgb = read_image_rgb(path)
            h, w = rgb.shape[:2]
            warn_sizes(meta, {(w, h)}, warn_once)
            if (w, h) != (camera.width, camera.height):
                warn_once("camera", f"images are {w}x{h}, the camera is {camera.width}x{camera.height}: "
                                    "projections are scaled to the image")
            mask_logits, joints, base, type_logits = model(image_tensor(rgb, size)[None].to(dev))
            probs = torch.softmax(type_logits[0], 0).cpu().numpy()
            robot = cfg.robots[int(probs.argmax())]
            joints_m = joints[0, :cfg.dof(robot)].cpu().numpy()
            base_m = base[0].cpu().numpy()
            mask_prob = torch.sigmoid(mask_logits[0]).cpu().numpy()
            mask_full = cv2.resize(mask_prob, (w, h), interpolation=cv2.INTER_LINEAR) >= 0.5
            name = path.stem
            cv2.imwrite(str(tmp / f"{name}_mask.png"), mask_full.astype(np.uint8) * 255)
            write_png(tmp / f"{name}_overlay.png",
                      draw_overlay(rgb, camera, mask_prob, joints_m, base_m, caption=f"{robot} ({probs.max():.2f})"))
            record = {
                "image": str(path), "robot": robot,
                "type_probabilities": {r: float(p) for r, p in zip(cfg.robots, probs)},
                "joint_names": cfg.joint_names[robot],
                "joints_camera_m": joints_m.tolist(), "base_camera_m": base_m.tolist(),
                "joints_px": [_px(uv) for uv in project_to_image(camera, joints_m, (w, h))],
                "base_px": _px(project_to_image(camera, base_m, (w, h))[0]),
                "mask": f"{name}_mask.png", "mask_fraction": float(mask_full.mean()),
                "overlay": f"{name}_overlay.png", "image_size": [w, h], "input_size": list(size),
                "camera": camera.to_json(),
            }
            (tmp / f"{name}.json").write_text(json.dumps(record, indent=2) + "\n")
            records.append(record)
            if progress:
                progress(k + 1, len(images))
    return records
