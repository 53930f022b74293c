"""Refine a fixed camera's ``T_camera_base`` by aligning the rendered robot to the network's masks.

With joint readings, the robot's silhouette in each frame is known up to ``T_camera_base``: render it (the
robot's meshes at FK(q), ``labeler.render.RobotRenderer``) and compare it with the network's predicted mask.
The silhouette's size pins the distance that the keypoints leave loose (their errors shrink the skeleton, so
keypoint fits put the robot too far), and its outline pins the rotation. The cost is the mean IoU over the
frames between the rendered and the predicted masks; Nelder-Mead over a 6-DoF correction of the start pose
(rotation vector, then translation, in the camera frame) maximises it. It cannot tell a wrong predicted mask
from a wrong pose: where the best rendered robot still overlaps the masks poorly, the masks are what is
wrong and the refinement can make poses worse (with stage 1's masks, 6 of 30 held-out UR recordings moved
from 5-20 cm off to 25-52 cm off, every one with a final IoU under 0.65), so the refinement is kept only when
the IoU rises and ends at a gate or more. The gate is the model's (``model_gate``: its config's
``silhouette_min_iou``), chosen on its own validation recordings (silhouette_gate.py), since how well the true
pose can overlap a model's masks depends on the masks. ``MIN_IOU`` is the gate of checkpoints from before
per-model gates: the shipped UR model's with its masks at 0.5 (30 validation recordings; with the pipeline's
crop-stage masks and the candidate starts every gate from 0 to 0.65 gave the same 2.23 cm median, 2.58 cm p75
and 6.0 cm worst, and the strictest of the tied gates was kept). With its masks at its own threshold
(mask_threshold.py, 0.85) the same recordings give 0.64 cm, 0.93 cm and 1.7 cm at every gate up to 0.70
(no refinement ended under 0.73); since 2026-12-21 the lowest of tied gates is chosen (silhouette_gate.py
says why), so its gate is 0: any refinement that raises the IoU is kept.

Rendering runs at ``scale`` of the camera's resolution (masks resampled to it) on at most ``max_frames``
frames spread over the recording, so a refinement costs up to ``(2 x (coarse_evaluations + max_evaluations) +
candidates) x frames`` renders. Measured on held-out recordings before the search of 2026-12-22 (below;
docs/benchmarks.md, "Answered investigations", joint median with readings): the whole step at ``scale`` 1.0 gives 0.34
against 0.55 cm for the shipped UR model and 1.78 against 2.20 cm for an iiwa transfer, at about twice the
time (``locate-camera --full-resolution``; not yet the default, since STEP keys the gates and evaluations);
the labels' masks instead of the network's 0.51 and 1.34 cm; twice the evaluations nothing; the half-resolution
optimum searched again at full resolution nothing either (2.38 cm for the iiwa; that option was removed).

Starts: Nelder-Mead only searches near its start (a few cm, a degree), and a keypoint fit can be off by more
than that: in distance (its errors shrink the skeleton: the robot fitted too far, its silhouette too small)
or in rotation (on one held-out recording every hybrid optimum was mirrored, 137 deg off, while its RANSAC
start was 15 deg off). So the mean IoU is first measured at candidates: the start moved along the line of
sight through the robot's centre by each of ``DEPTH_SCALES`` (the robot ``s`` times as far from the camera,
same place in the image) and the other poses the keypoint fit considered (``starts``: its RANSAC-PnP and
Kabsch starts and the optima it did not choose, ``RecordingPose.alternatives``), one render per frame each.
The search runs from the keypoint fit and, where a candidate overlaps the masks better, from the best one
too; the optimum with the higher IoU is returned (ties: the keypoint fit's). From the best candidate alone it
was sometimes worse, since Nelder-Mead ends in the optimum nearest its start (docs/benchmarks.md, "Answered
investigations"). ``depth_scales=(1.0,)`` without ``starts`` is the single search of before
2026-12-19. The IoU "before", which a kept refinement must beat, is the keypoint fit's own.

Search (since 2026-12-22): the correction's rotation turns the pose about the robot's centre (the mean of
its keypoints through the start, camera frame), not the camera's: about the camera's, a 1 deg turn also
moves a robot 2 m away by 3.5 cm, so rotation and translation are coupled and the simplex crawls along that
valley. And each search first runs with ``COARSE_FACTOR`` times the start simplex (up to
``COARSE_EVALUATIONS``), then with the start simplex from there. On 13 held-out iiwa recordings (a demo
transfer; docs/benchmarks.md, "Answered investigations") the optimum's IoU fell short of the true pose's on 8 with the
search before and on 1 now; joint median with readings 1.40 -> 0.64 cm, p75 3.21 -> 1.20 cm, at 62 against
37 s a recording; on 6 held-out UR recordings (the shipped model) 1.09 -> 0.48 cm, worst 2.32 -> 0.77 cm.
Where the masks are poor it cannot help: one iiwa recording's true pose overlaps them at 0.54, and both
searches end 67-74 cm off.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from armsight.labeler.camera import CameraIntrinsics
from armsight.labeler.kinematics import RobotModel
from armsight.labeler.transforms import make_transform

from .masks import mask_iou

MIN_IOU = 0.65                 # a refined pose is kept only where the rendered robot overlaps the masks this well
STEP_ROTATION_RAD = 0.02       # the start simplex: +-1.1 deg about each camera axis
STEP_TRANSLATION_M = (0.03, 0.03, 0.05)   # and 3 / 3 / 5 cm (depth is the loosest)
COARSE_FACTOR = 4.0            # each search first runs with this times the start simplex (4.6 deg, 12 / 12 / 20 cm)
COARSE_EVALUATIONS = 150       # for up to this many evaluations, then with the start simplex from its optimum
DEPTH_SCALES = (0.7, 0.8, 0.9, 1.0, 1.1, 1.2)  # start candidates: the robot this many times as far (fixed a priori)
START = "keypoint fit"         # the label of the search from the pose given
_STEPS = np.array([STEP_ROTATION_RAD] * 3 + list(STEP_TRANSLATION_M))
# what the step does, for stage keys (workflows/shipped_model.py): a gate or evaluation made with another step is stale
STEP = {"depth_scales": DEPTH_SCALES, "searches": "keypoint fit + best of depth candidates and fit alternatives",
        "scale": 0.5, "max_frames": 10, "max_evaluations": 200, "mesh_set": "collision",
        "simplex": (STEP_ROTATION_RAD, STEP_TRANSLATION_M), "coarse_factor": COARSE_FACTOR,
        "coarse_evaluations": COARSE_EVALUATIONS, "rotation_pivot": "robot"}


@dataclass(frozen=True)
class SilhouetteResult:
    """The refined pose (or the start, when ``kept`` is False), the mean IoU before and after (after: of the
    pose returned), the optimum found whether kept or not (``T_found``, ``iou_found``), the evaluations used
    the frames (indices into the inputs) that took part and the start the search began from."""

    T_camera_base: np.ndarray
    kept: bool
    iou_before: float
    iou_after: float
    evaluations: int
    frames: tuple[int, ...]
    T_found: np.ndarray
    iou_found: float
    start: str = START                 # the start of the search whose optimum is returned (START, "depth x0.9", ...)


def render_scale(full_resolution: bool) -> float:
    """The step's render scale: the camera's resolution (1.0) or the default, ``STEP["scale"]``."""
    return 1.0 if full_resolution else STEP["scale"]


def model_gate(model) -> float:
    """The gate ``model`` was tuned with (its config's ``silhouette_min_iou``), else ``MIN_IOU``."""
    return float(getattr(model.config, "silhouette_min_iou", MIN_IOU))


def spread_frames(n: int, max_frames: int) -> list[int]:
    """Indices of at most ``max_frames`` of ``n`` frames, evenly spread (all of them when n <= max_frames)."""
    if n <= max_frames:
        return list(range(n))
    return sorted({int(round(i)) for i in np.linspace(0, n - 1, max_frames)})


def mean_iou(renderer, T_camera_base: np.ndarray, geometries, targets: list[np.ndarray]) -> float:
    """Mean over frames of the IoU between the robot rendered through ``T_camera_base`` and the target."""
    return float(np.mean([mask_iou(renderer.render(T_camera_base, g)[1], t, both_empty=0.0)
                          for g, t in zip(geometries, targets)]))


def corrected_pose(x: np.ndarray, T0: np.ndarray, pivot: np.ndarray) -> np.ndarray:
    """``T0`` corrected by x: rotated by the rotation vector x[:3] about ``pivot`` (camera frame, m), then
    moved by x[3:] (camera frame, m)."""
    R = Rotation.from_rotvec(x[:3]).as_matrix()
    return make_transform(R, pivot - R @ pivot + x[3:]) @ T0


def correction_towards(T: np.ndarray, T0: np.ndarray, pivot: np.ndarray) -> np.ndarray:
    """The correction x with ``corrected_pose(x, T0, pivot) == T``."""
    D = np.asarray(T, float) @ np.linalg.inv(T0)
    R = D[:3, :3]
    return np.r_[Rotation.from_matrix(R).as_rotvec(), D[:3, 3] - pivot + R @ pivot]


def refine_by_silhouette(model: RobotModel, qs: list[np.ndarray], masks: list[np.ndarray],
                         camera: CameraIntrinsics, T_camera_base: np.ndarray, *, scale: float = 0.5,
                         mesh_set: str = "collision", max_frames: int = 10, max_evaluations: int = 200,
                         min_iou: float = MIN_IOU, depth_scales: tuple[float, ...] = DEPTH_SCALES,
                         starts: Sequence[np.ndarray] = (), backend: str | None = None,
                         coarse_factor: float = COARSE_FACTOR,
                         coarse_evaluations: int = COARSE_EVALUATIONS) -> SilhouetteResult:
    """Maximise the mean IoU between the robot rendered at FK(q) through ``T_camera_base`` and the predicted
    ``masks`` (bool or probability >= 0.5, each at ``camera``'s resolution), one pair per frame, searching
    from ``T_camera_base`` and from the best of the candidates: ``depth_scales`` and the poses ``starts``
    (4x4 ``T_camera_base``; e.g. ``RecordingPose.alternatives``; module docstring). Each search runs first
    with ``coarse_factor`` times the start simplex for up to ``coarse_evaluations`` evaluations, then
    with the start simplex from that optimum (``coarse_evaluations=0``: the fine search alone). The searches
    rotate the pose about the robot's centre (the mean of its keypoints through ``T_camera_base``)."""
    from armsight.labeler.render import RobotRenderer
    from armsight.labeler.transforms import transform_points

    from .lifting import keypoints_base_m

    if len(qs) != len(masks):
        raise ValueError(f"{len(qs)} joint readings for {len(masks)} masks")
    picked = spread_frames(len(qs), max_frames)
    for i in picked:
        m = np.asarray(masks[i])
        if m.shape != (camera.height, camera.width):
            raise ValueError(f"mask {i} is {m.shape[1]}x{m.shape[0]}, the camera {camera.width}x{camera.height}")
    small, targets = mask_targets(camera, [masks[i] for i in picked], scale)
    geometries = [model.fk(np.asarray(qs[i], float), mesh_set).T_base_geometries for i in picked]
    T0 = np.asarray(T_camera_base, float)
    if not depth_scales or min(depth_scales) <= 0:
        raise ValueError(f"depth_scales must be positive, got {depth_scales}")
    if coarse_factor <= 0:
        raise ValueError(f"coarse_factor must be positive, got {coarse_factor}")
    centre = np.mean([transform_points(T0, keypoints_base_m(model, np.asarray(qs[i], float))) for i in picked],
                     axis=(0, 1))
    # moving the robot by centre * (s - 1) in the camera frame puts it s times as far along that ray
    candidates = {START: np.zeros(6)}
    candidates |= {f"depth x{s:g}": np.r_[np.zeros(3), centre * (float(s) - 1.0)] for s in depth_scales if s != 1.0}
    candidates |= {f"fit candidate {k}": correction_towards(T, T0, centre) for k, T in enumerate(starts)}
    overlap = _Overlap(RobotRenderer(model, small, mesh_set=mesh_set, backend=backend), T0, centre, geometries,
                        targets)
    try:
        ious = {label: overlap(x) for label, x in candidates.items()}
        before = ious[START]
        best = max(ious, key=lambda label: (ious[label], label == START))     # ties keep the keypoint fit's
        searches = {label: _coarse_to_fine(overlap, candidates[label], max_evaluations, coarse_factor,
                                           coarse_evaluations) for label in dict.fromkeys((START, best))}
    finally:
        overlap.renderer.close()
    evaluations = overlap.evaluations
    # the higher IoU; ties keep the search from the keypoint fit
    start = min(searches, key=lambda label: (searches[label].fun, label != START))
    found = searches[start]
    after = float(-found.fun)
    T_found = corrected_pose(found.x, T0, centre)
    kept = after > before and after >= min_iou
    return SilhouetteResult(T_found if kept else T0, kept, before, after if kept else before, evaluations,
                            tuple(picked), T_found, after, start)


def mask_targets(camera: CameraIntrinsics, masks: list[np.ndarray], scale: float):
    """The camera at ``scale`` and each mask resampled to it (bool)."""
    small = camera.scaled(scale) if scale != 1.0 else camera
    size = (small.width, small.height)
    return small, [cv2.resize(np.asarray(m).astype(np.float32), size, interpolation=cv2.INTER_AREA) >= 0.5
                   for m in masks]


class _Overlap:
    """The mean IoU of the robot rendered through the correction x of ``T0`` (about ``pivot``) with the
    targets; counts calls."""

    def __init__(self, renderer, T0: np.ndarray, pivot: np.ndarray, geometries, targets: list[np.ndarray]):
        self.renderer, self.T0, self.pivot, self.geometries, self.targets = renderer, T0, pivot, geometries, targets
        self.evaluations = 0

    def __call__(self, x: np.ndarray) -> float:
        self.evaluations += 1
        return mean_iou(self.renderer, corrected_pose(x, self.T0, self.pivot), self.geometries, self.targets)


def _coarse_to_fine(objective, x0: np.ndarray, max_evaluations: int, coarse_factor: float, coarse_evaluations: int):
    """The search from ``x0`` with the start simplex scaled by ``coarse_factor``, then from its optimum with
    the start simplex itself (the fine search alone when ``coarse_evaluations`` is 0 or the factor 1)."""
    if coarse_evaluations > 0 and coarse_factor != 1.0:
        x0 = _search(objective, x0, _STEPS * coarse_factor, coarse_evaluations, 1e-4).x
    return _search(objective, x0, _STEPS, max_evaluations, 1e-4)


def _search(objective, x0: np.ndarray, steps: np.ndarray, max_evaluations: int, tolerance: float):
    """Nelder-Mead maximising ``objective`` from ``x0``, its start simplex ``x0 + diag(steps)``."""
    return minimize(lambda x: -objective(x), x0, method="Nelder-Mead",
                    options={"initial_simplex": np.vstack([x0, x0 + np.diag(steps)]), "maxfev": max_evaluations,
                             "xatol": tolerance, "fatol": tolerance})


def validation_error_at(gate_record: dict | None, iou: float) -> dict | None:
    """What a model's validation recordings say about a recording pose whose rendered robot overlaps the masks
    at mean IoU ``iou`` (the pose returned: refined where kept, else the keypoint fit's): the translation error
    (cm) of the validation recordings whose returned pose, under the chosen gate, overlapped no better
    ({"recordings", "of", "iou", "lowest_iou", "median_cm", "max_cm"}); ``recordings`` 0 when ``iou`` is below
    every validation recording's, where the validation recordings say nothing (measured on the held-out UR
    and Panda sets: those were 4.9-65.9 cm off). The worst of them bounds the error on the assumption that a
    worse overlap does not mean a better pose; on the held-out sets 58 of 59 recordings with a bound were
    within it. None without a record (a checkpoint whose gate was not chosen on validation recordings)."""
    rows = (gate_record or {}).get("recordings") or []
    gate = (gate_record or {}).get("chosen")
    if not rows or gate is None:
        return None
    returned = []
    for r in rows:
        kept = r["iou_found"] >= gate and r["iou_found"] > r["iou_before"]
        returned.append((r["iou_found"], r["found_cm"]) if kept else (r["iou_before"], r["start_cm"]))
    errors = [cm for u, cm in returned if u <= iou]
    out = {"recordings": len(errors), "of": len(rows), "iou": float(iou),
           "lowest_iou": float(min(u for u, _ in returned))}
    if errors:
        out.update(median_cm=float(np.median(errors)), max_cm=float(np.max(errors)))
    return out

UNKNOWN_NOTE = ("how far off: unknown (the model's gate was not chosen on validation recordings; a transfer has "
                "none, and its base's do not bound it: docs/benchmarks.md, answered investigations)")

def validation_note(v: dict | None) -> str | None:
    """One line for a person from ``validation_error_at``'s answer (None for None)."""
    if v is None:
        return None
    if not v["recordings"]:
        return (f"mask IoU {v['iou']:.2f} is below every one of the model's {v['of']} validation recordings "
                f"(lowest {v['lowest_iou']:.2f}): do not trust this T_camera_base, check the overlays")
    return (f"the {v['recordings']} of the model's {v['of']} validation recordings that overlapped their masks "
            f"no better (mask IoU {v['iou']:.2f}) were {v['max_cm']:.1f} cm off at worst ({v['median_cm']:.1f} "
            "median)")
