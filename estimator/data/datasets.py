"""Labelled datasets (docs/formats.md) as torch tensors: loading, validation, resizing, augmentation,
the training/validation split and the predict-the-mean baseline.

Images are resized to the model's input size (cv2 INTER_AREA) and scaled to 0..1; masks are resized the
same way and thresholded at 0.5. Joint and base positions are 3D in the camera frame (m), so resizing
leaves them unchanged. Robots with fewer joints than the model are padded with zeros and ``joint_valid``
0, which the joints loss leaves out.

Visibility: every target here asks only whether a keypoint is in frame (its pixel and 3D position are exact
either way), so ``unknown`` (in frame, labelled without depth, occlusion not checked) is used exactly like
``visible`` and ``occluded``: heatmap/pixel targets, ``keypoint_valid`` and the in-frame logit's target.
Nothing here counts confirmed-visible keypoints; code that does (occlusion statistics, a visible-only loss)
must not count ``unknown`` as visible (see ``labeler.frame_labels``). Masks of samples with
``occlusion_checked`` False are the whole rendered robot, occluders included.

Recordings: a sample's recording is its ``session`` (else its id's prefix before '/'). Two recordings are
one when dataset.json's ``sessions`` gives both the same ``source`` path. Without a source, within one load
the dataset folder and session name tell recordings apart; against a run's saved training recordings the
session name alone decides (which errs towards "not held-out"). A recording's display name is its session
name, prefixed with the dataset folder's name where two recordings share one (one-recording datasets from
``armsight label`` all call it 'session').
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch

from armsight.labeler.camera import CameraIntrinsics, in_image, project_points
from armsight.labeler.dataset import Dataset, Sample, read_dataset
from armsight.labeler.errors import InputError
from armsight.labeler.frame_labels import OUT_OF_FRAME, VISIBILITIES

from .augment import AugmentConfig, augment_sample, keypoints_px_of, training_sample_of
from .baseline import FRAME_SPLIT, HELD_OUT, Baseline, ImageContext, mean_baseline

VAL_SPLITS = ("recording", "frame")


@dataclass(frozen=True)
class Item:
    """One sample of one dataset, with the camera size (px) its images have."""

    dataset: Dataset
    sample: Sample
    image_size: tuple[int, int]

    def camera(self) -> dict:
        cams = self.dataset.meta.get("cameras") or {}
        return cams.get(self.sample.session) or self.dataset.meta["camera"]

    @property
    def session(self) -> str:
        """The recording's session name (the id's prefix before '/' for samples without one)."""
        return self.sample.session or self.sample.id.split("/")[0]

    def session_meta(self) -> dict:
        sessions = self.dataset.meta.get("sessions")
        return (sessions.get(self.session) or {}) if isinstance(sessions, dict) else {}

    @property
    def source(self) -> str | None:
        """The recorded session's path as dataset.json's ``sessions`` gives it (None if not given)."""
        src = self.session_meta().get("source")
        return str(src) if src else None

    def camera_model(self) -> str:
        """The session's ``camera_model`` from dataset.json, else the intrinsics as e.g. '512x424 fx365'."""
        name = self.session_meta().get("camera_model")
        if name:
            return str(name)
        cam = self.camera()
        return f"{int(cam['width'])}x{int(cam['height'])} fx{float(cam['fx']):.0f}"

    def recording_key(self) -> str:
        """Identity of the recording within one load: its source path, else dataset folder + session."""
        return self.source or f"{self.dataset.path.resolve()}::{self.session}"


@dataclass
class LoadedData:
    """Every sample of the datasets read, and the robots they hold (name -> joint names)."""

    items: list[Item]
    robots: dict[str, list[str]]
    paths: list[Path] = field(default_factory=list)
    recordings: list[str] = field(default_factory=list)   # per item: its recording's display name

    def __post_init__(self):
        if not self.recordings:
            self.recordings = recording_names(self.items)

    @property
    def image_sizes(self) -> set[tuple[int, int]]:
        return {it.image_size for it in self.items}

    def recording_refs(self, indices: list[int] | None = None) -> list[dict]:
        """One record per recording of the items (or of ``indices``): name, session, source, dataset."""
        refs: dict[str, dict] = {}
        for i in range(len(self.items)) if indices is None else indices:
            it = self.items[i]
            refs.setdefault(self.recordings[i], {"name": self.recordings[i], "session": it.session,
                                                 "source": it.source, "dataset": str(it.dataset.path)})
        return sorted(refs.values(), key=lambda r: r["name"])


def recording_names(items: list[Item]) -> list[str]:
    """Per item the display name of its recording: the session name, made unique across the recordings
    of ``items`` by the dataset folder's name (and a number if that is not enough)."""
    keys = [it.recording_key() for it in items]
    first: dict[str, Item] = {}
    for k, it in zip(keys, items):
        first.setdefault(k, it)
    by_session: dict[str, list[str]] = {}
    for k, it in first.items():
        by_session.setdefault(it.session, []).append(k)
    names: dict[str, str] = {}
    used: set[str] = set()
    for session, ks in by_session.items():
        for k in ks:
            name = session if len(ks) == 1 else f"{first[k].dataset.path.name}/{session}"
            base, n = name, 2
            while name in used:
                name, n = f"{base}#{n}", n + 1
            used.add(name)
            names[k] = name
    return [names[k] for k in keys]


def same_recording(a: dict, b: dict) -> bool:
    """Whether two recording records (``recording_refs``) are one recording: same source path where both
    have one, else the same session name."""
    if a.get("source") and b.get("source"):
        return a["source"] == b["source"]
    return a.get("session", a.get("name")) == b.get("session", b.get("name"))


def load_datasets(paths: list[str | Path], check_files: bool = True) -> LoadedData:
    """Read and validate dataset folders; InputError naming the file and problem on bad input."""
    items: list[Item] = []
    robots: dict[str, list[str]] = {}
    if not paths:
        raise InputError("no dataset given")
    for path in map(Path, paths):
        ds = read_dataset(path)
        if not ds.samples:
            raise InputError("samples.jsonl has no samples", path=path / "samples.jsonl")
        meta_robots = ds.meta.get("robots")
        if not isinstance(meta_robots, dict) or not meta_robots:
            raise InputError("dataset.json has no 'robots'", path=path / "dataset.json")
        if not isinstance(ds.meta.get("camera"), dict):
            raise InputError("dataset.json has no 'camera'", path=path / "dataset.json")
        for name, info in meta_robots.items():
            joints = list(info.get("joints") or [])
            if not joints:
                raise InputError(f"robot '{name}' lists no joints", path=path / "dataset.json")
            if name in robots and robots[name] != joints:
                raise InputError(f"robot '{name}' has joints {joints}, another dataset has {robots[name]}",
                                 path=path / "dataset.json")
            robots[name] = joints
        for line, s in enumerate(ds.samples, start=1):
            where = f"{path / 'samples.jsonl'} line {line}"
            if s.robot not in meta_robots:
                raise InputError(f"{where}: robot '{s.robot}' is not in dataset.json's robots")
            n = len(robots[s.robot])
            if np.shape(s.joints_camera_m) != (n, 3):
                raise InputError(f"{where}: joints_camera_m has shape {np.shape(s.joints_camera_m)}, "
                                 f"{s.robot} has {n} joints")
            if np.shape(s.base_camera_m) != (3,):
                raise InputError(f"{where}: base_camera_m must have 3 values")
            bad = next((v for v in [s.base_visibility, *(s.joint_visibility or [])] if v not in VISIBILITIES), None)
            if bad is not None:
                raise InputError(f"{where}: visibility {bad!r} is not one of {', '.join(VISIBILITIES)}")
            if check_files:
                for rel in (s.rgb, s.mask):
                    if not (path / rel).is_file():
                        raise InputError(f"file listed on line {line} of samples.jsonl is missing", path=path / rel)
            item = Item(ds, s, (0, 0))
            cam = item.camera()
            items.append(Item(ds, s, (int(cam["width"]), int(cam["height"]))))
    return LoadedData(items, robots, [Path(p) for p in paths])


@dataclass
class Augment:
    """Photometric augmentation only (geometry untouched, so every label stays valid)."""

    brightness: float = 0.25      # multiply by 1 +- this
    contrast: float = 0.25        # blend towards the image mean by 1 +- this
    saturation: float = 0.25      # blend towards grey by 1 +- this
    noise_std_max: float = 0.03   # Gaussian pixel noise, std drawn from 0..this (0..1 pixel units)
    blur_probability: float = 0.3  # Gaussian blur, sigma 0.5..1.2 px

    def __call__(self, image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """(H, W, 3) float32 0..1 -> augmented copy, clipped to 0..1."""
        x = image * rng.uniform(1 - self.brightness, 1 + self.brightness)
        mean = x.mean()
        x = (x - mean) * rng.uniform(1 - self.contrast, 1 + self.contrast) + mean
        grey = x @ np.array([0.299, 0.587, 0.114], np.float32)
        x = (x - grey[..., None]) * rng.uniform(1 - self.saturation, 1 + self.saturation) + grey[..., None]
        if rng.random() < self.blur_probability:
            x = cv2.GaussianBlur(x, (0, 0), float(rng.uniform(0.5, 1.2)))
        x = x + rng.normal(0.0, rng.uniform(0.0, self.noise_std_max), x.shape).astype(np.float32)
        return np.clip(x, 0.0, 1.0).astype(np.float32)


def resize_rgb(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> (height, width, 3) uint8 at ``size`` = (width, height)."""
    if image.shape[1] == size[0] and image.shape[0] == size[1]:
        return image
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA)


def resize_mask(mask: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Boolean mask -> boolean mask at ``size`` = (width, height) (area-averaged, then >= 0.5)."""
    if mask.shape[1] == size[0] and mask.shape[0] == size[1]:
        return mask.astype(bool)
    return cv2.resize(mask.astype(np.float32), size, interpolation=cv2.INTER_AREA) >= 0.5


def image_tensor(image_rgb: np.ndarray, size: tuple[int, int]) -> torch.Tensor:
    """uint8 RGB image of any size -> (3, height, width) float tensor in 0..1 at the model's input size."""
    return torch.from_numpy(resize_rgb(image_rgb, size).astype(np.float32) / 255.0).permute(2, 0, 1).contiguous()


class ArmDataset(torch.utils.data.Dataset):
    """Items as model inputs and targets.

    Yields dicts: ``image`` (3, H, W) 0..1, ``mask`` (H, W) 0/1, ``joints`` (J, 3) m, ``joint_valid`` (J,),
    ``base`` (3,) m, ``type`` (robot class index), ``index``. Decoded, resized images are kept in memory
    up to ``cache_mb``. Augmentation is seeded by (seed, epoch, index): the same sample gets the same
    augmentation in any process, worker or resumed run.
    """

    def __init__(self, items: list[Item], robots: list[str], n_joints: int, size: tuple[int, int],
                 augment=None, seed: int = 0, cache_mb: float = 512.0, reach_m: dict[str, float] | None = None):
        self.reach_m = reach_m          # given: keypoint targets (keypoint_targets) for the keypoint network
        self.items = items
        self.robots = list(robots)
        self.n_joints = n_joints
        self.size = size
        self.augment = augment
        self.seed = seed
        self.epoch = 0
        self._cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._cache_budget = int(cache_mb * 2**20)
        self._cache_bytes = 0
        for it in items:
            if it.sample.robot not in self.robots:
                raise InputError(f"robot '{it.sample.robot}' is not one of the model's robots {self.robots}")

    def __len__(self) -> int:
        return len(self.items)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def load(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """(H, W, 3) uint8 RGB and (H, W) bool mask at the input size."""
        if index in self._cache:
            return self._cache[index]
        it = self.items[index]
        rgb = resize_rgb(it.dataset.load_rgb(it.sample), self.size)
        mask = resize_mask(it.dataset.load_mask(it.sample), self.size)
        if self._cache_bytes + rgb.nbytes + mask.nbytes <= self._cache_budget:
            self._cache[index] = (rgb, mask)
            self._cache_bytes += rgb.nbytes + mask.nbytes
        return rgb, mask

    def targets(self, index: int) -> dict[str, torch.Tensor]:
        s = self.items[index].sample
        joints = np.zeros((self.n_joints, 3), np.float32)
        valid = np.zeros(self.n_joints, np.float32)
        j = np.asarray(s.joints_camera_m, np.float32)
        joints[: len(j)] = j
        valid[: len(j)] = 1.0
        return {"joints": torch.from_numpy(joints), "joint_valid": torch.from_numpy(valid),
                "base": torch.tensor(s.base_camera_m, dtype=torch.float32),
                "type": torch.tensor(self.robots.index(s.robot), dtype=torch.long),
                "index": torch.tensor(index, dtype=torch.long)}

    def input_camera(self, index: int) -> CameraIntrinsics:
        """The item's camera as the network sees it (resized to the input size)."""
        from ..networks.keypoint_model import camera_for_input

        return camera_for_input(CameraIntrinsics.from_json(self.items[index].camera()), self.size)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        if self.reach_m is not None:
            return self._keypoint_item(index)
        rgb, mask = self.load(index)
        image = rgb.astype(np.float32) / 255.0
        if self.augment is not None:
            image = self.augment(image, np.random.default_rng([self.seed, self.epoch, index]))
        out = {"image": torch.from_numpy(image).permute(2, 0, 1).contiguous(),
               "mask": torch.from_numpy(mask.astype(np.float32))}
        out.update(self.targets(index))
        return out

    def _keypoint_item(self, index: int) -> dict[str, torch.Tensor]:
        """Image, mask and targets with keypoint targets; an ``AugmentConfig`` augment warps them exactly."""
        rgb, mask = self.load(index)
        it = self.items[index]
        ts = training_sample_of(rgb, mask, self.input_camera(index), it.sample)
        # the labelled pixels are the full image's: to the input image's (pixel-centre convention)
        scale = np.array(self.size, float) / it.image_size
        ts.keypoints_px = (ts.keypoints_px + 0.5) * scale - 0.5
        rotation = np.eye(3)
        if self.augment is not None:
            rng = np.random.default_rng([self.seed, self.epoch, index])
            if isinstance(self.augment, AugmentConfig):
                ts = augment_sample(ts, rng, self.augment)
                rotation = ts.R_augmented_original
            else:
                ts.image = (self.augment(rgb.astype(np.float32) / 255.0, rng) * 255.0 + 0.5).astype(np.uint8)
        out = {"image": torch.from_numpy(ts.image.astype(np.float32) / 255.0).permute(2, 0, 1).contiguous(),
               "mask": torch.from_numpy(ts.mask.astype(np.float32))}
        out.update(self.targets(index))
        if self.augment is not None:
            R = torch.from_numpy(rotation.astype(np.float32))
            out["joints"] = out["joints"] @ R.T
            out["base"] = R @ out["base"]
        out.update(keypoint_targets(ts, 1 + self.n_joints, self.reach_m[it.sample.robot]))
        return out


DISTORTION_SLOTS = 14  # OpenCV's longest distortion vector; shorter ones are zero-padded


def keypoint_targets(ts, n_keypoints: int, reach_m: float) -> dict[str, torch.Tensor]:
    """Keypoint-network targets of a (possibly augmented) ``augment.TrainingSample``, base first, padded to
    ``n_keypoints``: ``keypoints_px`` (K, 2) the 3D points projected through the sample's camera (with its
    distortion), ``keypoint_valid`` (in frame: visible, occluded or unknown), ``keypoint_present`` (not padding),
    ``points_camera_m`` (K, 3), ``K_input`` (3, 3), ``distortion`` (14,), ``reach_m`` and
    ``undistort_offset_px`` (K, 2), the pinhole projection minus the distorted one (what undistortion adds
    at the true keypoint, so training back-projects distorted estimates to first order exactly)."""
    cam = ts.camera
    n = len(ts.points_camera_m)
    pts = np.zeros((n_keypoints, 3), np.float32)
    pts[:n] = ts.points_camera_m
    uv = np.zeros((n_keypoints, 2), np.float32)
    offset = np.zeros((n_keypoints, 2), np.float32)
    projected = project_points(cam, ts.points_camera_m)
    pinhole = project_points(CameraIntrinsics(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy),
                             ts.points_camera_m)
    finite = np.all(np.isfinite(projected), axis=1)
    uv[:n][finite] = projected[finite]
    offset[:n][finite] = (pinhole - projected)[finite]
    valid = np.zeros(n_keypoints, bool)
    valid[:n] = finite & np.array([v != OUT_OF_FRAME for v in ts.visibility]) & in_image(cam, projected)
    present = np.zeros(n_keypoints, bool)
    present[:n] = True
    dist = np.zeros(DISTORTION_SLOTS, np.float32)
    dist[: len(cam.distortion)] = cam.distortion
    return {"keypoints_px": torch.from_numpy(uv), "keypoint_valid": torch.from_numpy(valid),
            "keypoint_present": torch.from_numpy(present), "points_camera_m": torch.from_numpy(pts),
            "K_input": torch.from_numpy(cam.K.astype(np.float32)), "distortion": torch.from_numpy(dist),
            "reach_m": torch.tensor(reach_m, dtype=torch.float32),
            "undistort_offset_px": torch.from_numpy(offset)}


def split_indices(n: int, val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Seeded random split of frames into (train, validation) index lists (the paper's 80/20)."""
    if n < 2 or val_fraction <= 0:
        return list(range(n)), []
    perm = np.random.default_rng(seed).permutation(n)
    n_val = min(n - 1, max(1, int(round(n * val_fraction))))
    return sorted(perm[n_val:].tolist()), sorted(perm[:n_val].tolist())


def split_by_recording(recordings: list[str], val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Seeded split of whole recordings: round(val_fraction * n_recordings) of them (at least 1, at most all
    but one, when there are >= 2) go to validation; (train, validation) index lists of the items."""
    names = sorted(set(recordings))
    if len(names) < 2 or val_fraction <= 0:
        return list(range(len(recordings))), []
    n_val = min(len(names) - 1, max(1, int(round(len(names) * val_fraction))))
    val = {names[i] for i in np.random.default_rng(seed).permutation(len(names))[:n_val]}
    return ([i for i, r in enumerate(recordings) if r not in val],
            [i for i, r in enumerate(recordings) if r in val])


@dataclass
class Split:
    """Training and validation item indices and how they were drawn."""

    train: list[int]
    val: list[int]
    val_split: str                # what was done: "recording" or "frame"
    requested: str                # what the config asked for
    warning: str | None = None

    @property
    def protocol(self) -> str:
        """What the validation figures are: held-out recordings or frames of the training recordings."""
        if not self.val:
            return "none"
        return HELD_OUT if self.val_split == "recording" else FRAME_SPLIT


def make_split(data: LoadedData, val_split: str, val_fraction: float, seed: int) -> Split:
    """The run's split: by recording (default) or by frame. With one recording a recording split cannot
    hold any out, so it falls back to a frame split, with a warning that says so."""
    if val_split not in VAL_SPLITS:
        raise InputError(f"$val_split must be one of {', '.join(VAL_SPLITS)}, got '{val_split}'")
    n_rec = len(set(data.recordings))
    if val_split == "frame" or val_fraction <= 0:
        return Split(*split_indices(len(data.items), val_fraction, seed), "frame", val_split)
    if n_rec >= 2:
        return Split(*split_by_recording(data.recordings, val_fraction, seed), "recording", val_split)
    train, val = split_indices(len(data.items), val_fraction, seed)
    warning = (f"only one recording ({data.recordings[0]}): validating on a random {100 * val_fraction:.0f} % "
               "of its frames (frames of the training recording, not held-out); give two or more recordings "
               "for a held-out validation") if val else None
    return Split(train, val, "frame", val_split, warning)


def image_contexts(data: LoadedData) -> list[ImageContext]:
    """Per item what the 2D and grouped figures need (recording, camera model, camera, labelled pixels)."""
    cameras: dict[int, CameraIntrinsics] = {}
    out = []
    for it, name in zip(data.items, data.recordings):
        cam_json = it.camera()
        cam = cameras.setdefault(id(cam_json), CameraIntrinsics.from_json(cam_json))
        out.append(ImageContext(name, it.camera_model(), cam, keypoints_px_of(it.sample)))
    return out


def baseline_from_items(items: list[Item], robots: list[str], n_joints: int, size: tuple[int, int],
                        source: str) -> Baseline:
    """The predict-the-mean baseline of ``items``: per robot mean joints and base (camera frame, m) and the
    mean mask at the model's input ``size`` = (width, height), the majority robot type."""
    if not items:
        raise InputError("no samples to compute the predict-the-mean baseline from")

    def rows():
        for it in items:
            mask = resize_mask(it.dataset.load_mask(it.sample), size)
            yield it.sample.robot, it.sample.joints_camera_m, it.sample.base_camera_m, mask

    return mean_baseline(rows(), n_joints, source, robots)


def collate(rows: list[dict]) -> dict[str, torch.Tensor]:
    return {k: torch.stack([r[k] for r in rows]) for k in rows[0]}


class WarnOnce:
    """Calls ``warn(message)`` the first time each message key comes."""

    def __init__(self, warn=None):
        self.warn = warn or (lambda message: None)
        self.seen: set[str] = set()

    def __call__(self, key: str, message: str) -> None:
        if key not in self.seen:
            self.seen.add(key)
            self.warn(message)


def sizes_text(sizes) -> str:
    """``640x480`` / ``640x480 / 512x424``, or for many sizes ``150 sizes, 311x249 to 512x424`` (by area)."""
    ordered = sorted(sizes, key=lambda s: (s[0] * s[1], s))
    if len(ordered) <= 3:
        return " / ".join(f"{a}x{b}" for a, b in ordered)
    (a0, b0), (a1, b1) = ordered[0], ordered[-1]
    return f"{len(ordered)} sizes, {a0}x{b0} to {a1}x{b1}"


def warn_sizes(meta: dict, sizes: set, warn_once: WarnOnce) -> None:
    """Warn once about images of sizes the run's training images did not have (all of them in one line)."""
    trained = {tuple(s) for s in meta.get("source_sizes", [])}
    w, h = meta["input_size"]
    other = {tuple(s) for s in sizes} - trained if trained else set()
    if other:
        warn_once(f"sizes{sorted(other)}", f"images of {sizes_text(other)}, the model was trained on images of "
                                           f"{sizes_text(trained)}: resizing to {w}x{h} (3D outputs assume the "
                                           "training camera's view)")
