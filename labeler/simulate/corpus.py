"""Training corpora of many short simulated recordings (``armsight simulate-corpus``), written straight as a
labelled dataset (docs/formats.md) with labels from the simulation's truth.

Each *placement* is one recording: its own camera model and intrinsics, camera pose, closed lab room
(``lab.py``: walls, ceiling, posters, furniture, clutter, cables, shadows), lights, people and maybe a
second, unlabelled robot, and ``frames`` independent random arm configurations (free of self-collision).
Only what training needs is rendered: one object-index pass (the visible robot mask, and the depth that
decides whether a joint is hidden by something in front) and one shaded colour pass with shadows, through
armsight's fast shader and decimated robot meshes (``meshes.simplified_parts``); no depth stream, no
calibration capture, no full-silhouette pass.

Everything is drawn from ``(seed, placement)``: the same seed gives the same dataset whatever the number of
workers (each placement is planned and rendered from its own generators, and every placement rebuilds the
room, clutter, people and lights in the same order, so no earlier placement leaves a trace).

Dataset layout: ``rgb/<session>/<frame>.png``, ``mask/<session>/<frame>.png``, ``samples.jsonl`` (``depth``
is null), ``dataset.json`` with ``cameras`` (per session), ``sessions`` (per session: ``camera_model``,
``T_camera_base``, the scene summary) and ``corpus_config``. Session names are ``c<seed>-<placement>``, so
corpora from different seeds never share a recording name.

Placements are tasks of an engine (``engine.py``: worker processes here, or a Ray cluster), each written as
one part (``parts.py``); a run on a cluster that fails keeps its finished placements for the next run.
"""

from __future__ import annotations

import contextlib
import json
import time
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path

import cv2
import numpy as np
import trimesh

from ..camera import CameraIntrinsics, in_image, project_points
from ..collision import SelfCollision
from ..dataset import Sample, atomic_folder, write_dataset_files, write_image, write_mask
from ..engine import EngineConfig, LocalPool, RayCluster, open_engine
from ..errors import InputError
from ..kinematics import RobotModel
from ..parts import clear_dead_attempts, dead_attempts, fingerprint, make_part, merge_parts, stored_result
from ..robots import registry_names, robot_spec
from ..transforms import invert, look_at, make_transform, matrix_from_rpy, transform_points
from . import scene as sc
from .cameras import CAMERA_MODELS, corpus_camera
from .lab import LabSpec, random_lab
from .trajectory import random_configuration

FAMILIES = {"ur": ("ur3", "ur5", "ur10"), "iiwa": ("iiwa",), "panda": ("panda",)}


@dataclass
class CorpusConfig:
    """What a corpus holds; ranges are drawn per placement (units in the names)."""

    robots: tuple[str, ...] = FAMILIES["ur"]
    placements: int = 300
    frames: int = 10                                  # per placement
    seed: int = 0
    cameras: tuple[str, ...] = CAMERA_MODELS
    max_side_px: int = 640                            # longer image side (cameras scaled down to it)
    robot_span: tuple[float, float] = (0.4, 1.2)      # the robot's reach over the shorter image side
    distance_m: tuple[float, float] = (0.6, 5.0)      # camera to working volume, hard limits
    elevation_deg: tuple[float, float] = (-5.0, 65.0)
    roll_std_deg: float = 4.0
    off_centre_probability: float = 0.25
    pedestal_probability: float = 0.6
    clutter: tuple[int, int] = (8, 16)
    people_probability: float = 0.5
    second_robot_probability: float = 0.25
    occlusion_margin_m: float = 0.03
    shadows: bool = True
    jpeg_probability: float = 0.3
    workers: int = 2
    backend: str | None = None

    def validate(self) -> None:
        for name in self.robots:
            robot_spec(name)
        for c in self.cameras:
            if c not in CAMERA_MODELS:
                raise InputError(f"unknown camera model '{c}'; valid: {', '.join(CAMERA_MODELS)}")
        if self.placements < 1 or self.frames < 1:
            raise InputError("placements and frames must be >= 1")
        if self.max_side_px < 64:
            raise InputError("max side must be >= 64 px")


@dataclass
class SecondRobotPlan:
    name: str
    T_base_base2: np.ndarray
    q: np.ndarray


@dataclass
class PlacementPlan:
    """One recording of a corpus (picklable)."""

    index: int
    session: str
    robot: str
    camera_model: str
    camera: CameraIntrinsics
    T_base_camera: np.ndarray
    q: np.ndarray                                     # (frames, dof)
    lab: LabSpec
    second: SecondRobotPlan | None
    sensor: dict
    summary: dict


@dataclass
class PlacementRecord:
    """What the dataset keeps of a rendered placement (small: the plan's textures and meshes stay in the
    worker)."""

    session: str
    robot: str
    camera_model: str
    camera: CameraIntrinsics
    T_camera_base: np.ndarray
    sensor: dict
    summary: dict

    @classmethod
    def of(cls, plan: "PlacementPlan") -> "PlacementRecord":
        return cls(plan.session, plan.robot, plan.camera_model, plan.camera, invert(plan.T_base_camera),
                   plan.sensor, plan.summary)


def _rng(*key: int) -> np.random.Generator:
    return np.random.default_rng([int(k) for k in key])


def camera_pose(rng: np.random.Generator, config: CorpusConfig, camera: CameraIntrinsics, reach_m: float,
                floor_z_m: float) -> tuple[np.ndarray, dict]:
    """``T_base_camera`` at a distance where the robot's reach spans a drawn share of the shorter image
    side, from a random azimuth and elevation, looking at the working volume (or past it, off centre),
    with a slight roll."""
    short_px, f_px = (camera.height, camera.fy) if camera.height <= camera.width else (camera.width, camera.fx)
    span = rng.uniform(*config.robot_span)
    distance = float(np.clip(reach_m * f_px / (span * short_px), *config.distance_m))
    look = np.array([0.0, 0.0, 0.35 * reach_m]) + rng.normal(0, 0.1 * reach_m, 3)
    azimuth = rng.uniform(-np.pi, np.pi)
    elevation = np.deg2rad(rng.uniform(*config.elevation_deg))
    eye = look + distance * np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                                      np.sin(elevation)])
    eye[2] = max(eye[2], floor_z_m + 0.3)
    off = rng.random() < config.off_centre_probability
    yaw = rng.choice([-1, 1]) * rng.uniform(0.2, 0.35) * camera.width / camera.fx if off else 0.0
    roll = np.deg2rad(rng.normal(0, config.roll_std_deg))
    T = look_at(eye, look) @ make_transform(matrix_from_rpy([0.0, yaw, roll]), np.zeros(3))
    return T, {"distance_m": float(np.linalg.norm(eye - look)), "height_above_floor_m": float(eye[2] - floor_z_m),
               "elevation_deg": float(np.degrees(elevation)), "robot_span": float(span), "off_centre": bool(off)}


class _Models:
    """Robot models and self-collision checkers, made once per process."""

    def __init__(self):
        self.models: dict[str, RobotModel] = {}
        self.checkers: dict[str, SelfCollision] = {}

    def model(self, name: str) -> RobotModel:
        if name not in self.models:
            self.models[name] = RobotModel(robot_spec(name))
        return self.models[name]

    def checker(self, name: str) -> SelfCollision:
        if name not in self.checkers:
            self.checkers[name] = SelfCollision(self.model(name))
        return self.checkers[name]


def plan_placement(config: CorpusConfig, index: int, models: _Models) -> PlacementPlan:
    """Draw placement ``index`` of the corpus: robot, camera, configurations, room, second robot, sensor."""
    rng = _rng(config.seed, index, 0)
    robot = config.robots[index % len(config.robots)]
    model = models.model(robot)
    camera_model = config.cameras[int(rng.integers(len(config.cameras)))]
    camera = corpus_camera(camera_model, rng, config.max_side_px)
    q = np.array([random_configuration(rng, model, models.checker(robot)) for _ in range(config.frames)])
    reach = sc.robot_reach_m(model)
    floor_z = -float(rng.uniform(0.4, 0.95)) if rng.random() < config.pedestal_probability else 0.0
    T_base_camera, cam_summary = camera_pose(rng, config, camera, reach, floor_z)

    second = None
    keep_out = []
    others = [n for n in registry_names() if n != robot]
    if others and rng.random() < config.second_robot_probability:
        name2 = others[int(rng.integers(len(others)))]
        model2 = models.model(name2)
        reach2 = sc.robot_reach_m(model2)
        cam_xy = T_base_camera[:2, 3]
        for _ in range(20):
            angle = rng.uniform(-np.pi, np.pi)
            xy = np.array([np.cos(angle), np.sin(angle)]) * (reach + reach2 + rng.uniform(0.3, 1.5))
            if np.linalg.norm(xy - cam_xy) > reach2 + 0.8:
                break
        else:
            xy = None
        if xy is not None:
            T2 = make_transform(matrix_from_rpy([0, 0, rng.uniform(-np.pi, np.pi)]), [*xy, floor_z])
            q2 = np.array([random_configuration(rng, model2, models.checker(name2)) for _ in range(config.frames)])
            second = SecondRobotPlan(name2, T2, q2)
            keep_out.append((xy, reach2 + 0.1))
    lab = random_lab(rng, reach, T_base_camera, floor_z, config.frames, config.clutter, config.people_probability,
                     keep_out)
    sensor = {"blur_sigma_px": float(rng.uniform(0.3, 0.9)), "shot_gain": float(rng.uniform(0.02, 0.12)),
              "read_noise": float(rng.uniform(1.0, 3.0)), "exposure": float(rng.uniform(0.75, 1.25)),
              "jpeg_quality": int(rng.integers(70, 96)) if rng.random() < config.jpeg_probability else None}
    summary = {**cam_summary, **lab.summary, "second_robot": second.name if second else None}
    return PlacementPlan(index, f"c{config.seed}-{index:04d}", robot, camera_model, camera, T_base_camera, q, lab,
                         second, sensor, summary)


_NOISE_BANK = np.random.default_rng(12345).standard_normal(1 << 22, dtype=np.float32)


def _unit_noise(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Standard normal noise of ``shape``: a window of a fixed bank at a random offset and stride sign (a
    fresh draw per pixel costs more than the rest of the sensor model)."""
    n = int(np.prod(shape))
    if n > _NOISE_BANK.size // 2:
        return rng.standard_normal(shape, dtype=np.float32)
    start = int(rng.integers(0, _NOISE_BANK.size - n))
    window = _NOISE_BANK[start:start + n]
    return (window if rng.random() < 0.5 else -window).reshape(shape)


def sensor_image(rgb: np.ndarray, sensor: dict, rng: np.random.Generator) -> np.ndarray:
    """Rendered colour -> a camera image: exposure, blur, shot and read noise, optional JPEG round trip."""
    img = rgb.astype(np.float32) * sensor["exposure"]
    img = cv2.GaussianBlur(img, (0, 0), sensor["blur_sigma_px"])
    std = np.sqrt(sensor["read_noise"] ** 2 + sensor["shot_gain"] * np.clip(img, 0, None))
    img = np.clip(img + _unit_noise(rng, img.shape) * std, 0, 255).round().astype(np.uint8)
    if sensor["jpeg_quality"] is not None:
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, sensor["jpeg_quality"]])
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    return img


def keypoint_labels(camera: CameraIntrinsics, points_camera_m: np.ndarray, index: np.ndarray, depth: np.ndarray,
                    margin_m: float) -> tuple[list, list[str]]:
    """Pixels (None behind the camera) and visibility of camera-frame points: ``out_of_frame`` off the image
    or behind the camera; ``occluded`` where another object (index >= 2) is more than ``margin_m`` in front;
    else ``visible`` (the robot's own links do not hide its joints, as in the labeller)."""
    uv = project_points(camera, points_camera_m)
    inside = in_image(camera, uv)
    px, vis = [], []
    for p, q, ok in zip(points_camera_m, uv, inside):
        if not np.isfinite(q).all():
            px.append(None)
            vis.append("out_of_frame")
            continue
        px.append([float(q[0]), float(q[1])])
        if not ok:
            vis.append("out_of_frame")
            continue
        u = int(np.clip(round(q[0]), 0, camera.width - 1))
        v = int(np.clip(round(q[1]), 0, camera.height - 1))
        hidden = index[v, u] >= 2 and 0 < depth[v, u] < p[2] - margin_m
        vis.append("occluded" if hidden else "visible")
    return px, vis


class CorpusRenderer:
    """A process's renderer for corpus placements: every registry robot loaded once (decimated meshes), the
    room, clutter, people and lights rebuilt per placement."""

    def __init__(self, backend: str | None = None, shadows: bool = True):
        from ..meshes import geometry_meshes, simplified_parts
        from ..render import Renderer

        self.models = _Models()
        self.shadows = shadows
        self.renderer = Renderer(CameraIntrinsics(640, 480, 500.0, 500.0, 319.5, 239.5), backend=backend,
                                 supersample=1, fast_shading=True, multisample=False, zfar_m=40.0)
        self.robots = registry_names()
        for name in self.robots:
            model = self.models.model(name)
            parts = geometry_meshes(model.visual, model.spec.mesh_colors)
            self.renderer.add_object(f"robot:{name}", [simplified_parts(p) for p in parts])
        self._placement_objects: list[str] = []

    def _build(self, plan: PlacementPlan) -> None:
        r = self.renderer
        r.set_camera(plan.camera)
        for name in self._placement_objects:
            r.remove_object(name)
        r.clear_lights()
        T_camera_base = invert(plan.T_base_camera)
        lab = plan.lab
        r.add_object("room", [[sc._textured_plane(p.size_m, p.texture, p.tile_m)] for p in lab.planes])
        r.set_poses("room", [T_camera_base @ p.T_base_plane for p in lab.planes])
        names = ["room"]
        if lab.clutter:
            r.add_object("clutter", [[trimesh.util.concatenate(lab.clutter)]])
            r.set_poses("clutter", [T_camera_base])
            names.append("clutter")
        for k, (height, colour) in enumerate(lab.people_look):
            r.add_object(f"person{k}", [[trimesh.util.concatenate(sc.person_meshes(height, colour))]])  # one draw
            names.append(f"person{k}")
        self._placement_objects = names
        r.add_directional_light(T_camera_base @ lab.key_light.T_base_light, lab.key_light.color_rgb,
                                lab.key_light.intensity)
        for lamp in lab.lamps:
            r.add_point_light(transform_points(T_camera_base, lamp.position_base_m[None])[0], lamp.color_rgb,
                              lamp.intensity)
        r.set_ambient(lab.ambient)
        for name in self.robots:   # unused robots stay hidden at the base (inside the room's bounds)
            r.set_visible(f"robot:{name}", name == plan.robot or (plan.second is not None and name == plan.second.name))
            r.set_poses(f"robot:{name}", T_camera_base @ self.models.model(name).fk(
                np.clip(np.zeros(self.models.model(name).dof), self.models.model(name).lower_limits,
                        self.models.model(name).upper_limits)).T_base_geometries)

    def render(self, plan: PlacementPlan, root: Path, seed: int, margin_m: float) -> list[dict]:
        """Render and write the placement's frames under ``root``; returns their samples (contract dicts)."""
        r = self.renderer
        self._build(plan)
        T_camera_base = invert(plan.T_base_camera)
        model = self.models.model(plan.robot)
        occluders = [n for n in self._placement_objects]
        if plan.second is not None:
            occluders.append(f"robot:{plan.second.name}")
        (root / "rgb" / plan.session).mkdir(parents=True, exist_ok=True)
        (root / "mask" / plan.session).mkdir(parents=True, exist_ok=True)
        samples = []
        for i, q in enumerate(plan.q):
            rng = _rng(seed, plan.index, 1, i)
            fk = model.fk(q)
            r.set_poses(f"robot:{plan.robot}", T_camera_base @ fk.T_base_geometries)
            if plan.second is not None:
                m2 = self.models.model(plan.second.name)
                r.set_poses(f"robot:{plan.second.name}",
                            T_camera_base @ plan.second.T_base_base2 @ m2.fk(plan.second.q[i]).T_base_geometries)
            for k, track in enumerate(plan.lab.people_xy):
                r.set_poses(f"person{k}", [T_camera_base @ make_transform(np.eye(3), [*track[i], plan.lab.floor_z_m])])
            depth, index = r.render_depth([f"robot:{plan.robot}", *occluders], window_objects=[f"robot:{plan.robot}"])
            color, _ = r.render_color(shadows=self.shadows)
            rgb = sensor_image(color, plan.sensor, rng)
            mask = index == 1
            name = f"{i:06d}.png"
            rgb_rel, mask_rel = f"rgb/{plan.session}/{name}", f"mask/{plan.session}/{name}"
            write_image(root / rgb_rel, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
            write_mask(root / mask_rel, mask)
            joints_cam = transform_points(T_camera_base, fk.joints_base_m)
            base_cam = T_camera_base[:3, 3]
            px, vis = keypoint_labels(plan.camera, np.vstack([base_cam[None], joints_cam]), index, depth, margin_m)
            samples.append(Sample(
                id=f"{plan.session}/{i:06d}", robot=plan.robot, rgb=rgb_rel, depth=None, mask=mask_rel,
                q=[float(v) for v in q], joints_camera_m=joints_cam.tolist(), base_camera_m=base_cam.tolist(),
                joints_px=px[1:], joint_visibility=vis[1:], session=plan.session, frame=i, base_px=px[0] or [],
                base_visibility=vis[0]).to_json() | {"coverage": float(mask.mean())})
        return samples

    def close(self) -> None:
        self.renderer.close()


_worker: CorpusRenderer | None = None


def _init_worker(single_thread: bool) -> None:
    import os

    if single_thread:
        os.environ["LP_NUM_THREADS"] = "1"   # the processes already use every core


def render_placement(config: CorpusConfig, index: int, root: str,
                     renderer: CorpusRenderer | None = None) -> tuple[PlacementRecord, list[dict], float]:
    """Plan and render placement ``index`` with ``renderer``, or with this worker process's own renderer
    (made once and kept for the process's life: closing an EGL context ends the process's EGL display)."""
    global _worker
    if renderer is None:
        if _worker is None:
            _worker = CorpusRenderer(config.backend, config.shadows)
        _worker.shadows = config.shadows     # a Ray worker serves every corpus its driver makes
        renderer = _worker
    t = time.perf_counter()
    plan = plan_placement(config, index, renderer.models)
    samples = renderer.render(plan, Path(root), config.seed, config.occlusion_margin_m)
    return PlacementRecord.of(plan), samples, time.perf_counter() - t


def _session_meta(plan: PlacementRecord, samples: list[dict]) -> dict:
    cover = [s["coverage"] for s in samples]
    return {"camera_model": plan.camera_model, "frames": len(samples), "robot": plan.robot,
            "T_camera_base": plan.T_camera_base.tolist(), "sensor": plan.sensor,
            "coverage_mean": float(np.mean(cover)), **plan.summary}


def _part_name(index: int) -> str:
    return f"placement-{index:06d}"


def placement_part(config: CorpusConfig, parts: str, index: int,
                   renderer: CorpusRenderer | None = None) -> tuple[PlacementRecord, list[dict], float]:
    """``render_placement`` as part of the folder ``parts`` (an engine's task): whole or not at all, and not
    made again once there."""
    return make_part(parts, _part_name(index), lambda folder: render_placement(config, index, str(folder), renderer))


def _placements(config: CorpusConfig, parts: Path, todo: list[int], cluster: RayCluster | None):
    """Yield (index, (record, samples, seconds)) for the placements ``todo`` as they finish: on a Ray cluster, in
    worker processes, or in this process."""
    task = partial(placement_part, config, str(parts))
    if cluster is not None:
        results = cluster.map(task, todo)
    elif config.workers > 0:
        results = LocalPool(min(config.workers, len(todo)), _init_worker, (config.workers > 1,)).map(task, todo)
    else:
        renderer = CorpusRenderer(config.backend, config.shadows)
        try:
            for k in todo:
                yield k, placement_part(config, str(parts), k, renderer)
        finally:
            renderer.close()
        return
    with contextlib.closing(results):
        for i, result in results:
            yield todo[i], result


def _resume_key(config: CorpusConfig) -> str:
    """What the placements depend on: everything but the number of processes."""
    return fingerprint({"corpus": {k: v for k, v in asdict(config).items() if k != "workers"}})


def make_corpus(config: CorpusConfig, out: Path, overwrite: bool = False, progress=None,
                engine: EngineConfig | None = None) -> dict:
    """Simulate and write the corpus dataset into ``out`` (atomically) with ``engine`` (default: worker
    processes here); returns a summary with timings, the placements ``resumed`` from an earlier run that failed
    (a resumable engine's) and the task attempts that died and were ``retried``.

    ``progress(done, total)`` counts finished frames.
    """
    config.validate()
    engine = engine or EngineConfig()
    total = config.placements * config.frames
    t0 = time.perf_counter()
    names = [_part_name(k) for k in range(config.placements)]
    resume = _resume_key(config) if engine.resumable else None
    with open_engine(engine, cpus=config.workers or None) as cluster, \
            atomic_folder(Path(out), overwrite=overwrite, resume=resume) as tmp:
        parts = tmp / ".parts"
        parts.mkdir(exist_ok=True)
        clear_dead_attempts(parts)
        results = {k: r for k, name in enumerate(names) if (r := stored_result(parts, name)) is not None}
        resumed = len(results)
        done = sum(len(r[1]) for r in results.values())
        if progress and done:
            progress(done, total)
        todo = [k for k in range(config.placements) if k not in results]
        if todo:
            with contextlib.closing(_placements(config, parts, todo, cluster)) as finished:
                for k, result in finished:
                    results[k] = result
                    done += len(result[1])
                    if progress:
                        progress(done, total)
        retried = dead_attempts(parts)
        merge_parts(parts, names, tmp)
        plans = [results[k][0] for k in range(config.placements)]
        all_samples = [results[k][1] for k in range(config.placements)]
        render_s = sum(results[k][2] for k in range(config.placements))
        robots = {}
        for name in sorted({p.robot for p in plans}, key=list(config.robots).index):
            spec = robot_spec(name)
            robots[name] = {"joints": list(spec.joints), "dof": spec.dof, "base_frame": spec.base_frame,
                            "flange_frame": spec.flange_frame}
        flat = [s for samples in all_samples for s in samples]
        cfg = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(config).items()}
        meta = {"robots": robots, "camera": plans[0].camera.to_json(),
                "cameras": {p.session: p.camera.to_json() for p in plans},
                "sessions": {p.session: _session_meta(p, s) for p, s in zip(plans, all_samples)},
                "simulated": True, "labels": "simulation truth", "corpus_config": cfg}
        write_dataset_files(tmp, meta, [Sample.from_json(s) for s in flat])
        (tmp / "coverage.json").write_text(json.dumps({s["id"]: s["coverage"] for s in flat}) + "\n")
    wall = time.perf_counter() - t0
    models = sorted({p.camera_model for p in plans})
    return {"placements": len(plans), "frames": len(flat), "wall_s": wall, "render_s": render_s,
            "frames_per_s": len(flat) / wall, "camera_models": models, "robots": list(robots),
            "engine": engine.kind, "resumed": resumed, "retried": retried}
