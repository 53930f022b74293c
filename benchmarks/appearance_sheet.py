"""A contact sheet of the wide appearance randomisation (estimator/data/appearance.py), and its cost per image.

``python benchmarks/appearance_sheet.py [--dataset DIR ...] [--real DIR] [--out PNG] [--timing N]``:
frames of the labelled datasets (default: a tiny corpus simulated here, UR5, Panda and iiwa, ~20 s), each
row one frame at the keypoint arch's input size (256x212): the frame as the network sees it unaugmented, then
augmented with ``with_appearance(keypoint augmentation, wide=True)``. With ``--real DIR`` the first row holds
photographs from DIR (letterboxed), to hold the randomised robots against. ``--labels`` outlines the mask and
dots the keypoints (they must sit on the recoloured robot). ``--timing N`` times ``augment_sample`` over N
draws with the old and the wide appearance on the same frames (ms/image, this machine) and prints both.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from armsight.labeler.dataset import write_image

SIZE = (256, 212)
OUT = Path(__file__).parent / "results" / "appearance" / "contact_sheet.png"


def simulate_corpus(root: Path, robots=("ur5", "panda", "iiwa"), frames: int = 4, seed: int = 3) -> list[Path]:
    """A few simulated, labelled frames per robot under ``root`` (the estimator tests' fixture, smaller)."""
    from armsight.labeler.labelling import LabelConfig, label_sessions
    from armsight.labeler.simulate.recorder import SimulateConfig, simulate_session

    out = []
    for robot in robots:
        simulate_session(SimulateConfig(robot=robot, frames=frames, seed=seed, capture_frames=2, workers=0),
                         root / robot, overwrite=True)
        T = np.array(json.loads((root / robot / "truth.json").read_text())["T_camera_base"])
        label_sessions([root / robot / "session"], [T], root / f"{robot}_dataset", LabelConfig(workers=1))
        out.append(root / f"{robot}_dataset")
    return out


def training_samples(datasets: list[Path], per_dataset: int, size: tuple[int, int] = SIZE) -> list:
    """``augment.TrainingSample``s at the input ``size``, ``per_dataset`` spread over each dataset, as the
    training loop builds them (estimator.data)."""
    from armsight.estimator.data.augment import training_sample_of
    from armsight.estimator.data.datasets import ArmDataset, load_datasets

    out = []
    for path in datasets:
        data = load_datasets([str(path)])
        ds = ArmDataset(data.items, sorted(data.robots), max(len(j) for j in data.robots.values()), size, None, 0, 0)
        for i in np.linspace(0, len(data.items) - 1, per_dataset).round().astype(int):
            rgb, mask = ds.load(int(i))
            it = data.items[int(i)]
            ts = training_sample_of(rgb, mask, ds.input_camera(int(i)), it.sample)
            ts.keypoints_px = (ts.keypoints_px + 0.5) * np.array(size, float) / it.image_size - 0.5
            out.append(ts)
    return out


def labelled(sample) -> np.ndarray:
    """The sample's image with its mask outlined (green) and in-frame keypoints dotted (red; occluded yellow)."""
    img = sample.image.copy()
    contours, _ = cv2.findContours(sample.mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(img, contours, -1, (0, 255, 0), 1)
    for (u, v), vis in zip(sample.keypoints_px, sample.visibility):
        if vis != "out_of_frame" and np.isfinite(u):
            cv2.circle(img, (int(round(u)), int(round(v))), 2, (255, 0, 0) if vis == "visible" else (255, 220, 0), -1)
    return img


def letterbox(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``image`` scaled into a black tile of ``size`` = (width, height)."""
    tw, th = size
    h, w = image.shape[:2]
    f = min(tw / w, th / h)
    small = cv2.resize(image, (max(1, round(w * f)), max(1, round(h * f))), interpolation=cv2.INTER_AREA)
    tile = np.zeros((th, tw, 3), np.uint8)
    y0, x0 = (th - small.shape[0]) // 2, (tw - small.shape[1]) // 2
    tile[y0:y0 + small.shape[0], x0:x0 + small.shape[1]] = small
    return tile


def real_photos(folder: Path, count: int) -> list[np.ndarray]:
    """Up to ``count`` RGB photographs (png, jpg) of ``folder``, spread evenly over their names' order."""
    paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
    paths = [paths[i] for i in np.unique(np.linspace(0, len(paths) - 1, count).round().astype(int))] if paths else []
    return [cv2.cvtColor(cv2.imread(str(p), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB) for p in paths]


def appearance_sheet(samples: list, config, columns: int = 8, seed: int = 0, real: list[np.ndarray] = (),
                     tile_px: tuple[int, int] = SIZE, labels: bool = False) -> np.ndarray:
    """(H, W, 3) RGB grid: a row of ``real`` photographs (if any), then per sample the unaugmented frame and
    ``columns`` - 1 draws of ``augment_sample`` with ``config`` (rng seeded (seed, row, column))."""
    from armsight.estimator.data.augment import augment_sample

    rows = []
    if len(real):
        tiles = [letterbox(p, tile_px) for p in real[:columns]]
        rows.append(np.hstack(tiles + [np.zeros_like(tiles[0])] * (columns - len(tiles))))
    for r, s in enumerate(samples):
        tiles = [labelled(s) if labels else s.image]
        for c in range(1, columns):
            out = augment_sample(s, np.random.default_rng([seed, r, c]), config)
            tiles.append(labelled(out) if labels else out.image)
        rows.append(np.hstack([letterbox(t, tile_px) for t in tiles]))
    return np.vstack(rows)


def time_augment(samples: list, config, draws: int) -> float:
    """Mean ms per ``augment_sample`` call with ``config`` over ``draws`` draws cycling through ``samples``."""
    from armsight.estimator.data.augment import augment_sample

    augment_sample(samples[0], np.random.default_rng(0), config)          # warm: photo loading, caches
    t = time.perf_counter()
    for i in range(draws):
        augment_sample(samples[i % len(samples)], np.random.default_rng([1, i]), config)
    return (time.perf_counter() - t) / draws * 1000.0


def main() -> None:
    from armsight.estimator.data.augment import AugmentConfig, GeometricAugment, with_appearance

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", type=Path, action="append", help="labelled dataset (repeatable)")
    parser.add_argument("--real", type=Path, help="folder of real photographs for the first row")
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--frames", type=int, default=2, help="frames per dataset")
    parser.add_argument("--columns", type=int, default=8)
    parser.add_argument("--tile", type=int, default=152, help="tile width in px (height keeps 256x212's aspect)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--labels", action="store_true")
    parser.add_argument("--timing", type=int, default=0, help="draws to time (0: no timing)")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    # train.py's keypoint augmentation, crops included
    base = AugmentConfig(geometric=GeometricAugment(crop_probability=0.3, crop_fill_range=(0.5, 0.9)))
    wide = with_appearance(base, wide=True)
    with tempfile.TemporaryDirectory() as tmp:
        datasets = args.dataset or simulate_corpus(Path(tmp))
        samples = training_samples(datasets, args.frames)
    real = real_photos(args.real, args.columns) if args.real else []
    tile = (args.tile, round(args.tile * SIZE[1] / SIZE[0]))
    sheet = appearance_sheet(samples, wide, args.columns, args.seed, real, tile, args.labels)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_image(args.out, cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"wrote {args.out} ({sheet.shape[1]}x{sheet.shape[0]}, {args.out.stat().st_size / 1e6:.2f} MB)")
    if args.timing:
        old_ms, wide_ms = time_augment(samples, base, args.timing), time_augment(samples, wide, args.timing)
        print(f"augment_sample at {SIZE[0]}x{SIZE[1]}: old {old_ms:.2f} ms/image, wide {wide_ms:.2f} ms/image "
              f"(+{wide_ms - old_ms:.2f})")


if __name__ == "__main__":
    main()
