"""Choose a model's silhouette gate (``silhouette_min_iou``) on its validation recordings, and keep it in the
checkpoint.

The silhouette step (silhouette.py) keeps a refined ``T_camera_base`` only where the rendered robot ends up
overlapping the network's masks at least this well; how well the true pose can overlap them depends on the
model's masks (the UR base model's reach 0.8-0.9 IoU, the Panda transfer's about 0.5), so each model gets its
own. The recordings are those the checkpoint held out for validation (its ``val_sessions``; never a test
set): each through the pipeline with its joint readings (both stages, the robot known), one ``T_camera_base``
per recording (recording_pose.py, hybrid) and the refinement run without a gate; then, per gate, the pose
kept (the refined one where its final IoU is at least the gate and above the start's, else the keypoint
fit's) against the truth: median, 75th percentile and worst translation error over recordings. The chosen
gate has the lowest median, then the lowest 75th percentile, then the lowest worst error, and of gates that
tie on all three, the lowest: a refinement that raises the IoU is kept unless the validation recordings show
that refinements ending that low made poses worse. Gates tie where no validation refinement ended between
them, so the validation recordings say nothing there, and the evidence elsewhere is that such refinements
help: on the Panda's validation recordings every refinement that raised the IoU, down to a final 0.32, cut the
error (28.8 -> 8.8 cm, 55.0 -> 1.7 cm); with the shipped UR model's thresholded masks its gate of 0.70 (the
strictest tie, the rule until 2026-12-21; no validation refinement ended under 0.73) turned away 3 + 3
held-out refinements, leaving 16.3 and 19.3 cm at worst where the optimum was 13.6 and 3.5 cm; and the
demo's iiwa transfer, inheriting that gate, turned away an optimum 0.4 cm off (IoU 0.64) for a keypoint fit
27 cm off. Where a pose overlaps its masks worse than every validation recording, ``validation_error_at``
says so (``locate-camera`` and ``predict`` print it) instead of the gate discarding it silently.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .tuning import by_recording, validation_indices

GATES = (0.0, 0.3, 0.4, 0.45, 0.5, 0.55, 0.6, 0.65, 0.7, 0.75)
RULE = "lowest median, then lowest p75, then lowest worst, then the lowest gate"


@dataclass(frozen=True)
class GateChoice:
    """The chosen gate, the table it was chosen from (per gate: kept, median/p75/max cm), the per-recording
    rows (keypoint fit's and ungated optimum's error, cm; IoU before and found) and where they came from."""

    chosen: float
    table: list[dict]
    recordings: list[dict]
    dataset: str
    rule: str = RULE

    def to_json(self) -> dict:
        return asdict(self)


def recording_inputs(model, data, contexts, items: list[int]):
    """One recording's items through the pipeline with their joint readings (both stages, the robot known):
    (FrameKeypoints per item, predicted masks at the model's mask_threshold, the robot's RobotModel, the camera,
    the true T_camera_base)."""
    from ..inference.masks import model_mask_threshold, robot_mask
    from ..inference.pipeline import network_keypoints, robot_model
    from ..inference.recording_pose import FrameKeypoints
    from .metrics import true_T_camera_base

    frames, masks = [], []
    threshold = model_mask_threshold(model)
    for i in items:
        s = data.items[i].sample
        net = network_keypoints(model, data.items[i].dataset.load_rgb(s), contexts[i].camera, robot=s.robot)
        frames.append(FrameKeypoints(i, np.asarray(s.q, float), *net.keypoints()))
        masks.append(robot_mask(net.mask_prob, threshold))
    s0 = data.items[items[0]].sample
    kin = robot_model(s0.robot)
    truth = true_T_camera_base(kin, np.asarray(s0.q, float), s0.base_camera_m, s0.joints_camera_m)
    return frames, masks, kin, contexts[items[0]].camera, truth


def refinements(model, data, contexts, indices: list[int], progress=None) -> list[dict]:
    """Per recording of the items ``indices``: the keypoint fit's and the ungated silhouette optimum's
    translation error (cm) against the truth, the optimum's IoU and the start's; recordings whose keypoint
    fit fails are left out. ``progress(done, total)`` counts recordings."""
    from armsight.labeler.transforms import pose_error

    from ..inference.recording_pose import camera_base_from_recording
    from ..inference.silhouette import refine_by_silhouette

    groups = by_recording(data, indices)
    rows = []
    for k, (name, items) in enumerate(groups.items()):
        frames, masks, kin, cam, truth = recording_inputs(model, data, contexts, items)
        pose = camera_base_from_recording(kin, frames, cam, bootstrap=0)
        if pose.ok:
            sil = refine_by_silhouette(kin, [f.q for f in frames], masks, cam, pose.T_camera_base, min_iou=0.0,
                                       starts=pose.alternatives)
            rows.append({"recording": name, "start_cm": 100.0 * pose_error(pose.T_camera_base, truth)[0],
                         "found_cm": 100.0 * pose_error(sil.T_found, truth)[0], "iou_before": sil.iou_before,
                         "iou_found": sil.iou_found, "start": sil.start})
        if progress:
            progress(k + 1, len(groups))
    return rows


def gate_table(rows: list[dict], gates=GATES) -> list[dict]:
    """Per gate: recordings whose refinement it keeps, and the median / p75 / worst error (cm) of the poses
    kept (the refined one where kept, else the keypoint fit's)."""
    if not rows:
        raise ValueError("no recording to choose a gate on")
    out = []
    for gate in gates:
        kept = [r["iou_found"] >= gate and r["iou_found"] > r["iou_before"] for r in rows]
        err = np.array([r["found_cm"] if k else r["start_cm"] for r, k in zip(rows, kept)])
        out.append({"gate": float(gate), "kept": int(sum(kept)), "median_cm": float(np.median(err)),
                    "p75_cm": float(np.percentile(err, 75)), "max_cm": float(err.max())})
    return out


def choose_gate(table: list[dict]) -> float:
    """The gate of ``RULE`` (figures compared at 0.01 cm)."""
    return min(table, key=lambda t: (round(t["median_cm"], 2), round(t["p75_cm"], 2), round(t["max_cm"], 2),
                                     t["gate"]))["gate"]


def choose_silhouette_gate(checkpoint: Path, dataset: Path, recordings: int = 30, gates=GATES,
                           progress=None) -> GateChoice:
    """The gate for the model in ``checkpoint`` (run folder or .pt), chosen on up to ``recordings`` of its
    validation recordings in ``dataset`` (the dataset it trained on)."""
    import torch

    from ..data.datasets import image_contexts, load_datasets
    from ..networks.checkpoint import load_run

    threads = torch.get_num_threads()
    torch.set_num_threads(1)    # the renderer shares the cores
    try:
        model, meta = load_run(checkpoint)
        data = load_datasets([str(dataset)])
        indices = validation_indices(meta, data, recordings, Path(dataset))
        rows = refinements(model, data, image_contexts(data), indices, progress)
    finally:
        torch.set_num_threads(threads)
    if not rows:
        from armsight.labeler.errors import InputError

        raise InputError("the keypoint fit failed on every validation recording: no gate to choose", path=dataset)
    table = gate_table(rows, gates)
    return GateChoice(choose_gate(table), table, rows, str(dataset))


def write_gate(checkpoint: Path, choice: GateChoice) -> Path:
    """Set ``choice.chosen`` as the checkpoint's ``silhouette_min_iou`` (model config) and keep the choice in
    its meta (``silhouette_gate``), atomically; returns the file written."""
    from ..networks.checkpoint import write_model_setting

    return write_model_setting(checkpoint, "silhouette_min_iou", choice.chosen, "silhouette_gate", choice.to_json(),
                               "the silhouette gate")


