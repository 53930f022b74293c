"""The labelling job: sessions + calibration -> one dataset (``armsight label``).

Frames are labelled in worker processes (one renderer each, both cores by default); the dataset is written
into a temporary folder and renamed into place only when every frame is done. The first bad frame (or
Ctrl-C) stops the run: queued chunks are dropped and running ones stop before their next frame. A frame
without a depth image (an RGB-only session, or a frame whose depth/ file is absent) is labelled without the
occlusion check (``frame_labels``): whole rendered mask, in-frame points ``unknown``, ``occlusion_checked``
False. A session's camera is fixed (one ``T_camera_base``) or on the flange (``CameraOnFlange``, an eye-in-hand
calibration): then each frame's ``T_camera_base = inv(T_base_flange @ T_flange_camera)`` from its joints.

Chunks are tasks of an engine (``engine.py``: those worker processes, or a Ray cluster), each written as one
part (``parts.py``); a run on a cluster that fails keeps its finished chunks for the next run with the same
inputs.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import signal
import time
from dataclasses import asdict, dataclass, field, replace
from multiprocessing import get_context
from pathlib import Path

import cv2
import numpy as np

from .calibration.result import CameraOnFlange
from .camera import CameraIntrinsics
from .dataset import Sample, atomic_folder, link_or_copy, write_dataset_files, write_image, write_mask
from .engine import EngineConfig, LocalPool, RayCluster, open_engine
from .errors import InputError
from .frame_labels import DEFAULT_OCCLUSION_MARGIN_M, label_frame, point_visibility
from .parts import clear_dead_attempts, dead_attempts, fingerprint, make_part, merge_parts, stored_result
from .robots import RobotSpec
from .session import Frame, Session, load_session, read_depth, read_rgb


@dataclass
class LabelConfig:
    """Options of ``armsight label``."""

    occlusion_margin_m: float = DEFAULT_OCCLUSION_MARGIN_M
    mesh_set: str = "visual"
    # fraction of each mesh's triangles kept (quadric decimation, render.RobotRenderer); 1: the files' meshes,
    # exact. 0.5 keeps the silhouette (mask IoU >= 0.999 against the full UR5/UR10/Panda meshes, depth within
    # 1 mm p99) for a few per cent more frames/s where the meshes are heavy (benchmarks/label_speed.py)
    mesh_fraction: float = 1.0
    backend: str | None = None
    workers: int = 0                  # 0: one per core, at most 2 per session's frames
    skip_bad_frames: bool = False
    link_images: bool = True          # hard-link rgb/depth (copy across file systems)
    overlays: Path | None = None
    chunk_frames: int = 16

    def __post_init__(self) -> None:
        check_label_config(self)


def check_label_config(config: LabelConfig) -> None:
    """InputError (naming the setting) for options ``label`` cannot run with."""
    if not 0.0 < config.mesh_fraction <= 1.0:
        raise InputError(f"$mesh_fraction must be in (0, 1], got {config.mesh_fraction}")
    if config.occlusion_margin_m < 0:
        raise InputError(f"$occlusion_margin_m must be >= 0, got {config.occlusion_margin_m}")
    if config.chunk_frames < 1 or config.workers < 0:
        raise InputError("$chunk_frames must be >= 1 and $workers >= 0")


@dataclass
class LabelStats:
    """What a labelling run did, and where its time went (s, summed over workers)."""

    frames: int = 0
    frames_without_depth: int = 0     # labelled without the occlusion check (no depth image)
    skipped: list[str] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=lambda: {"kinematics": 0.0, "render": 0.0,
                                                               "occlusion": 0.0, "io": 0.0})
    wall_s: float = 0.0
    resumed: int = 0                  # chunks an earlier, failed run of a resumable engine had finished
    retried: int = 0                  # chunk attempts that died (their worker lost) and were run again

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.wall_s if self.wall_s > 0 else 0.0


@dataclass(frozen=True)
class _Job:
    """One chunk of frames of one session, as sent to a worker: part ``part`` of the folder ``out``."""

    session_name: str
    robot: RobotSpec
    camera: CameraIntrinsics
    depth_unit_m: float
    T_camera_base: np.ndarray | CameraOnFlange     # fixed camera, or on the flange (per frame: frame_camera_base)
    frames: tuple[Frame, ...]
    out: Path
    config: LabelConfig
    part: str = ""


class _Context:
    """Per-process robot model and renderer, reused across chunks of the same robot and camera."""

    def __init__(self):
        self._key = None
        self.model = None
        self.renderer = None

    def get(self, robot: RobotSpec, camera: CameraIntrinsics, config: LabelConfig):
        from .kinematics import RobotModel
        from .render import RobotRenderer

        key = (robot, camera, config.mesh_set, config.mesh_fraction, config.backend)
        if key != self._key:
            if self.renderer is not None:
                self.renderer.close()
            self.model = RobotModel(robot)
            self.renderer = RobotRenderer(self.model, camera, config.mesh_set, config.backend,
                                          keep_fraction=config.mesh_fraction)
            self._key = key
        return self.model, self.renderer

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None
            self._key = None


_WORKER_CONTEXT: _Context | None = None  # one per worker process, created in _worker_init
_WORKER_STOP = None                      # the run's stop Event, shared by its workers


def _worker_init(stop) -> None:
    global _WORKER_CONTEXT, _WORKER_STOP
    # Ctrl-C reaches the whole process group: only the parent handles it (it sets ``stop``)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # one rasterizer thread per worker (llvmpipe): the workers already use every core
    os.environ.setdefault("LP_NUM_THREADS", "1")
    _WORKER_CONTEXT, _WORKER_STOP = _Context(), stop


def _label_chunk_in_worker(job: _Job):
    global _WORKER_CONTEXT
    if _WORKER_CONTEXT is None:          # a Ray worker: no initializer; its context lives as long as it does
        _WORKER_CONTEXT = _Context()
    return _label_part(job, _WORKER_CONTEXT, _WORKER_STOP)


def _label_part(job: _Job, context: _Context, stop=None):
    """``label_chunk`` as part ``job.part`` of the folder ``job.out``: whole or not at all (a chunk cut short by
    ``stop`` is not kept), and not labelled again once there."""
    return make_part(job.out, job.part, lambda folder: label_chunk(replace(job, out=folder), context, stop),
                     complete=lambda result: stop is None or not stop.is_set())


def label_chunk(job: _Job, context: _Context, stop=None
                ) -> tuple[list[dict], list[tuple[int, str]], dict[str, float]]:
    """Label a chunk; returns sample dicts, bad frames (index, message) and time per stage.

    Returns early, before the next frame, once the Event ``stop`` is set, and at the first bad frame unless
    bad frames are skipped."""
    from .label_overlays import draw_label_overlay

    cfg = job.config
    times = {"kinematics": 0.0, "render": 0.0, "occlusion": 0.0, "io": 0.0}
    samples, bad = [], []
    for frame in job.frames:
        if stop is not None and stop.is_set():
            break
        model, renderer = context.get(job.robot, job.camera, cfg)  # cached; built after the stop check
        t0 = time.perf_counter()
        try:
            rgb = read_rgb(frame.rgb, job.camera, frame.index) if cfg.overlays else None
            if rgb is None:
                _check_rgb_header(frame.rgb, job.camera, frame.index)
            measured = read_depth(frame.depth, job.camera, job.depth_unit_m, frame.index) if frame.depth else None
        except InputError as exc:
            bad.append((frame.index, str(exc)))
            if not cfg.skip_bad_frames:
                break
            continue
        t1 = time.perf_counter()
        fk = model.fk(frame.q, cfg.mesh_set)
        T_camera_base = frame_camera_base(job.T_camera_base, fk.T_base_flange)
        t2 = time.perf_counter()
        depth_r, mask_r = renderer.render(T_camera_base, fk.T_base_geometries)
        t3 = time.perf_counter()
        label = label_frame(job.camera, T_camera_base, fk.joints_base_m, depth_r, mask_r, measured,
                            cfg.occlusion_margin_m)
        base_vis = point_visibility(job.camera, label.base_camera_m[None], label.base_px[None], depth_r,
                                    measured, cfg.occlusion_margin_m)[0]
        t4 = time.perf_counter()
        stem = f"{job.session_name}/{frame.index:06d}.png"
        write_mask(job.out / "mask" / stem, label.mask)
        if cfg.link_images:
            link_or_copy(frame.rgb, job.out / "rgb" / stem)
            if frame.depth is not None:
                link_or_copy(frame.depth, job.out / "depth" / stem)
        if cfg.overlays:
            over = draw_label_overlay(rgb, label.mask, label.joints_px, label.joint_visibility, label.base_px)
            path = job.out / ".overlays" / stem
            path.parent.mkdir(parents=True, exist_ok=True)
            write_image(path, cv2.cvtColor(over, cv2.COLOR_RGB2BGR))
        samples.append(Sample(
            id=f"{job.session_name}/{frame.index:06d}", robot=job.robot.name, rgb=f"rgb/{stem}",
            depth=f"depth/{stem}" if frame.depth is not None else None, mask=f"mask/{stem}",
            q=[float(v) for v in frame.q], joints_camera_m=_rows(label.joints_camera_m),
            base_camera_m=[float(v) for v in label.base_camera_m], joints_px=_rows(label.joints_px),
            joint_visibility=label.joint_visibility, session=job.session_name, frame=frame.index,
            base_px=_rows(label.base_px[None])[0], base_visibility=base_vis,
            occlusion_checked=label.occlusion_checked).to_json())
        t5 = time.perf_counter()
        times["io"] += (t1 - t0) + (t5 - t4)
        times["kinematics"] += t2 - t1
        times["render"] += t3 - t2
        times["occlusion"] += t4 - t3
    return samples, bad, times


def frame_camera_base(placement: np.ndarray | CameraOnFlange, T_base_flange: np.ndarray) -> np.ndarray:
    """One frame's ``T_camera_base``: the fixed camera's, or the hand camera's at this flange pose."""
    if isinstance(placement, CameraOnFlange):
        return placement.T_camera_base(T_base_flange)
    return placement


def _placement_json(placement: np.ndarray | CameraOnFlange) -> dict:
    if isinstance(placement, CameraOnFlange):
        return {"mount": "eye_in_hand", "T_flange_camera": np.asarray(placement.T_flange_camera).tolist()}
    return {"T_camera_base": np.asarray(placement).tolist()}


def _rows(a: np.ndarray) -> list[list[float | None]]:
    return [[float(v) if np.isfinite(v) else None for v in row] for row in np.asarray(a)]


def _check_rgb_header(path: Path, camera: CameraIntrinsics, frame: int) -> None:
    """Cheap validation of a colour PNG without decoding it fully: signature, size, bit depth, length."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(33)
            fh.seek(-12, os.SEEK_END)
            tail = fh.read(12)
    except OSError as exc:
        raise InputError(f"cannot read: {exc}", path=path, frame=frame) from None
    if len(head) < 33 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        raise InputError("not a PNG file", path=path, frame=frame)
    if tail[4:8] != b"IEND":
        raise InputError("PNG is truncated (no IEND chunk)", path=path, frame=frame)
    width, height = int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    bit_depth, color_type = head[24], head[25]
    if (width, height) != (camera.width, camera.height):
        raise InputError(f"image is {width}x{height}, the camera is {camera.width}x{camera.height}", path=path,
                         frame=frame)
    if bit_depth != 8 or color_type not in (0, 2, 4, 6):
        raise InputError(f"colour image must be 8-bit grey or RGB(A), got bit depth {bit_depth}, colour type "
                         f"{color_type}", path=path, frame=frame)


def unique_session_names(paths: list[Path]) -> list[str]:
    """Dataset-wide names for sessions: each folder's shortest path suffix that no other session shares.

    A lone ``a/session`` stays ``session``; ``rec_0/session`` and ``rec_1/session`` become ``rec_0-session`` and
    ``rec_1-session`` (all of them, not only the later ones). The same folder twice gets ``-2``, ``-3``, ...
    """
    parts = [p.resolve().parts[1:] or (p.resolve().name,) for p in paths]
    names: list[str] = []
    for i, own in enumerate(parts):
        others = [q for j, q in enumerate(parts) if j != i and q != own]
        k = 1
        while k < len(own) and any(q[-k:] == own[-k:] for q in others):
            k += 1
        name = base = "-".join(own[-k:])
        n = 2
        while name in names:
            name, n = f"{base}-{n}", n + 1
        names.append(name)
    return names


def _camera_key(T) -> dict:
    """A session's camera for the resume key: its fixed ``T_camera_base`` or its pose on the flange."""
    if isinstance(T, CameraOnFlange):
        return {"T_flange_camera": np.asarray(T.T_flange_camera, float).tolist()}
    return {"T_camera_base": np.asarray(T, float).tolist()}


def _stat(path: Path | None) -> list[int] | None:
    if path is None:
        return None
    try:
        st = os.stat(path)
    except OSError:
        return None
    return [st.st_size, st.st_mtime_ns]


def _resume_key(sessions: list[Session], names: list[str], T_camera_bases: list[np.ndarray],
                config: LabelConfig) -> str:
    """What the chunks depend on: the sessions (frames, joint values, image files' sizes and times), their
    calibrations and the options but the number of processes."""
    return fingerprint({
        "sessions": [[name, repr(s.robot), s.camera.to_json(), s.depth_unit_m, _camera_key(T),
                      [[f.index, str(f.rgb), str(f.depth), np.asarray(f.q, float).tolist(), _stat(f.rgb),
                        _stat(f.depth)] for f in s.frames]]
                     for s, name, T in zip(sessions, names, T_camera_bases)],
        "config": {k: str(v) if isinstance(v, Path) else v for k, v in asdict(config).items() if k != "workers"}})


def label_sessions(session_paths: list[Path], T_camera_bases: list[np.ndarray | CameraOnFlange], out: Path,
                   config: LabelConfig | None = None, overwrite: bool = False, robot: RobotSpec | None = None,
                   progress=None, engine: EngineConfig | None = None) -> LabelStats:
    """Label every frame of the sessions (each with its ``T_camera_base``, or ``CameraOnFlange`` for a camera
    on the hand) into the dataset folder ``out``, the chunks run by ``engine`` (default: worker processes here).

    ``progress(n_done, n_total)`` is called as frames finish. Raises InputError for bad input (unless
    ``config.skip_bad_frames``, which skips bad frames and lists them in the stats).
    """
    from .kinematics import RobotModel

    config = config or LabelConfig()
    engine = engine or EngineConfig()
    engine.validate()
    if len(T_camera_bases) != len(session_paths):
        raise ValueError("one T_camera_base per session is needed")
    check_label_config(config)          # again: fields may have been set after construction
    out = Path(out)
    if out.exists() and not overwrite:
        raise InputError("output already exists (use $overwrite to replace it)", path=out)
    stats = LabelStats()
    sessions: list[Session] = []
    models: dict[str, RobotModel] = {}
    for path in session_paths:
        probe = load_session(path, robot_override=robot, need_depth=False)
        spec = probe.robot
        if spec.name not in models:
            models[spec.name] = RobotModel(spec)
        m = models[spec.name]
        session = load_session(path, robot_override=robot, lower_limits=m.lower_limits,
                               upper_limits=m.upper_limits, need_depth=False)
        if session.bad_frames and not config.skip_bad_frames:
            raise next(iter(session.bad_frames.values()))
        stats.skipped += [str(e) for e in session.bad_frames.values()]
        sessions.append(session)
    cameras = {json.dumps(s.camera.to_json()) for s in sessions}
    names = unique_session_names([s.path for s in sessions])
    overlays = Path(config.overlays) if config.overlays else None
    if overlays is not None and overlays.exists() and not overwrite:
        raise InputError("overlay folder already exists (use $overwrite to replace it)", path=overlays)

    total = sum(len(s.frames) for s in sessions)
    t_start = time.perf_counter()
    resume = _resume_key(sessions, names, T_camera_bases, config) if engine.resumable else None
    workers = config.workers or min(os.cpu_count() or 1, 2)
    with open_engine(engine, cpus=workers) as cluster, atomic_folder(out, overwrite=overwrite, resume=resume) as tmp:
        parts = tmp / ".parts"
        parts.mkdir(exist_ok=True)
        clear_dead_attempts(parts)
        jobs = []
        for s, name, T in zip(sessions, names, T_camera_bases):
            frames = s.frames
            for i in range(0, len(frames), config.chunk_frames):
                T = T if isinstance(T, CameraOnFlange) else np.asarray(T, float)
                jobs.append(_Job(name, s.robot, s.camera, s.depth_unit_m, T,
                                 tuple(frames[i:i + config.chunk_frames]), parts, config, f"chunk-{len(jobs):06d}"))
        stored = {i: r for i, job in enumerate(jobs) if (r := stored_result(parts, job.part)) is not None}
        stats.resumed = len(stored)
        todo = [i for i in range(len(jobs)) if i not in stored]
        workers = max(1, min(workers, len(todo)))
        done, per_job = 0, [([], [])] * len(jobs)
        with contextlib.closing(_run_jobs([jobs[i] for i in todo], workers, cluster)) as results:
            ran = ((todo[j], result) for j, result in results)
            for i, (samples, bad, times) in _checked(itertools.chain(stored.items(), ran), config):
                per_job[i] = samples, [msg for _, msg in bad]
                for k, v in times.items():
                    stats.seconds[k] += v
                done += len(jobs[i].frames)
                if progress:
                    progress(done, total)
        stats.retried = dead_attempts(parts)
        merge_parts(parts, [job.part for job in jobs], tmp)
        all_samples = [d for samples, _ in per_job for d in samples]   # in frame order, however chunks finished
        stats.skipped += [msg for _, skipped in per_job for msg in skipped]
        if not all_samples:
            raise InputError("no frame could be labelled", path=session_paths[0])
        robots_meta = {}
        for s in sessions:
            robots_meta[s.robot.name] = {"joints": list(s.robot.joints), "dof": s.robot.dof,
                                         "base_frame": s.robot.base_frame, "flange_frame": s.robot.flange_frame}
        meta = {
            "robots": robots_meta,
            "camera": sessions[0].camera.to_json(),
            "cameras": {name: s.camera.to_json() for name, s in zip(names, sessions)} if len(cameras) > 1 else None,
            "sessions": {name: {"source": str(s.path.resolve()), "frames": len(s.frames), **_placement_json(T)}
                         for name, s, T in zip(names, sessions, T_camera_bases)},
            "skipped": stats.skipped,
            "label_config": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(config).items()},
        }
        meta = {k: v for k, v in meta.items() if v is not None}
        write_dataset_files(tmp, meta, [Sample.from_json(d) for d in all_samples])
        if overlays is not None:
            _move_overlays(tmp / ".overlays", overlays, overwrite)
    stats.frames = len(all_samples)
    stats.frames_without_depth = sum(not d["occlusion_checked"] for d in all_samples)
    stats.wall_s = time.perf_counter() - t_start
    return stats


def _checked(results, config: LabelConfig):
    """Stop at the first bad frame unless bad frames are skipped."""
    for i, result in results:
        if result[1] and not config.skip_bad_frames:
            raise InputError(result[1][0][1])
        yield i, result


def _move_overlays(src: Path, dst: Path, overwrite: bool) -> None:
    with atomic_folder(dst, overwrite=overwrite) as tmp:
        if src.is_dir():
            for p in src.iterdir():
                os.replace(p, tmp / p.name)
            src.rmdir()


def _run_jobs(jobs: list[_Job], workers: int, cluster: RayCluster | None = None):
    """Run the chunks ``jobs`` as parts, yielding (job index, result): as chunks finish on a Ray cluster or in
    worker processes, or in order in this process when ``workers == 1``. Closing the generator (or an error)
    stops the workers before it returns."""
    if not jobs:
        return
    if cluster is not None:
        results = cluster.map(_label_chunk_in_worker, jobs)
    elif workers == 1:
        context = _Context()
        try:
            for i, job in enumerate(jobs):
                yield i, _label_part(job, context)
        finally:
            # close now: a renderer left to the garbage collector can release the GL context mid-render
            context.close()
        return
    else:
        # queued chunks are dropped, running ones stop at their next frame (``stop``) and are waited for
        stop = get_context("spawn").Event()
        results = LocalPool(workers, _worker_init, (stop,), on_close=stop.set).map(_label_chunk_in_worker, jobs)
    with contextlib.closing(results):
        yield from results
