"""Hand-eye calibration on a real capture: held-out reprojection (leave one frame out) of armsight against
each OpenCV solver on the same frames, the target's spread in the world, and the reported uncertainty.

    .venv/bin/python benchmarks/real_handeye.py CAPTURE [--name NAME]

CAPTURE: a capture folder (e.g. made by scripts/import_industrial_calibration.py from ros-industrial/
industrial_calibration's ``examples/data/test_set_charuco``: an ABB robot holding a ChArUco board in front of a
static camera, flange poses logged). Real captures have no truth, so: the full calibration (verdict, std,
RMS, frames used); for each frame the full fit used, the calibration made without it (armsight: the whole
refinement; OpenCV: each closed-form solver on the same remaining frames' PnP poses) and the RMS of that
frame's detected corners against their prediction through ``T_camera_base @ T_base_flange @ T_flange_marker``;
and the spread of the board's pose in the base frame over the frames (``inv(T_camera_base) @ T_camera_marker``
from each frame's PnP, against ``T_base_flange @ T_flange_marker``) beside what the corners' detection noise
alone explains of it (the PnP covariance of the board's position at the estimated corner sigma). Writes
benchmarks/results/real_handeye/NAME.json.

A capture whose session.json says ``"mount": "eye_in_hand"`` (``test_set_10x10``: the camera on the robot, a
circle grid on the table) is calibrated as the eye-to-hand capture with the same model (``eye_to_hand_capture``):
X is then ``T_camera_flange``, Y ``T_base_target`` and the spread the target's in the flange frame, which is
its spread in the base frame (both sides of each frame's comparison moved by the same ``T_base_flange``).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from armsight.labeler.calibration.calibrate import CalibrateConfig, calibrate_capture, calibrate_observations
from armsight.labeler.calibration.handeye import METHODS, closed_form_starts
from armsight.labeler.calibration.refine import corner_model
from armsight.labeler.flange_poses import POSES_CSV, read_flange_poses, write_flange_poses
from armsight.labeler.transforms import invert, pose_error

RESULTS = Path(__file__).resolve().parent / "results" / "real_handeye"


def frame_rms_px(X: np.ndarray, Y: np.ndarray, obs, points: np.ndarray, camera) -> float:
    """RMS (px) of a frame's detected corners against their prediction through X, its flange pose and Y."""
    uv = corner_model(X, obs.T_base_flange, Y, points[obs.ids], camera, jacobians=False)["uv"]
    return float(np.sqrt(np.mean(np.sum((uv - obs.uv_px) ** 2, axis=1))))


def eye_to_hand_capture(capture: Path, folder: Path) -> Path:
    """An eye-in-hand poses capture as the eye-to-hand capture of the same model ``T_camera_target = X @ A_i @
    Y``: poses.csv holds ``A_i = inv(T_base_flange_i)``, so the fit's "T_camera_base" is ``T_camera_flange`` and
    its "T_flange_marker" ``T_base_target`` (the images linked, not copied)."""
    meta = json.loads((capture / "session.json").read_text())
    meta.pop("mount", None)
    folder.mkdir(parents=True)
    (folder / "session.json").write_text(json.dumps(meta))
    (folder / "rgb").symlink_to((capture / "rgb").resolve(), target_is_directory=True)
    write_flange_poses(folder / POSES_CSV, {k: invert(T) for k, T in read_flange_poses(capture / POSES_CSV).items()})
    return folder


def pnp_position_std_mm(obs, points: np.ndarray, camera, sigma_px: float) -> float:
    """What detection noise alone explains of a frame's board position: sqrt(trace) of the PnP covariance of
    the board's translation (camera frame, mm) at its PnP pose, corners with ``sigma_px`` noise each."""
    import cv2

    from armsight.labeler.transforms import rotvec_from_matrix

    T = obs.T_camera_marker
    _, J = cv2.projectPoints(points[obs.ids].reshape(-1, 1, 3), rotvec_from_matrix(T[:3, :3]), T[:3, 3],
                             camera.K, camera.dist)
    J = J[:, :6]                                      # d uv / d (rvec, tvec)
    cov = sigma_px ** 2 * np.linalg.inv(J.T @ J)
    return float(np.sqrt(np.trace(cov[3:, 3:])) * 1000.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("capture", type=Path)
    ap.add_argument("--name", default=None)
    args = ap.parse_args()
    name = args.name or args.capture.name
    mount = json.loads((args.capture / "session.json").read_text()).get("mount", "eye_to_hand")
    with tempfile.TemporaryDirectory() as tmp:
        source = eye_to_hand_capture(args.capture, Path(tmp) / "c") if mount == "eye_in_hand" else args.capture
        run = calibrate_capture(source)
    extra = run.calibration.extra
    points = run.spec.object_points()
    used = [o for o in run.observations if o.frame in set(run.refined.used)]
    config = CalibrateConfig(max_rms_px=50.0, reject_outliers=False)
    held_out: dict[str, list[float]] = {"armsight": []}
    for m in METHODS:
        held_out[m] = []
    for k, o in enumerate(used):
        rest = used[:k] + used[k + 1:]
        fit = calibrate_observations(rest, run.spec, run.camera, config).refined
        held_out["armsight"].append(frame_rms_px(fit.X, fit.Y, o, points, run.camera))
        starts, _ = closed_form_starts(np.array([r.T_base_flange for r in rest]),
                                       np.array([r.T_camera_marker for r in rest]))
        for m in METHODS:
            held_out[m].append(frame_rms_px(starts[m].X, starts[m].Y, o, points,
                                            run.camera) if m in starts else np.inf)
    X, Y = run.refined.X, run.refined.Y
    spread = [pose_error(invert(X) @ o.T_camera_marker, o.T_base_flange @ Y) for o in used]
    explained = [pnp_position_std_mm(o, points, run.camera, extra["corner_sigma_px"]) for o in used]
    rows = {m: {"median_px": float(np.median(v)), "rms_px": float(np.sqrt(np.mean(np.square(v))))}
            for m, v in held_out.items()}
    best = min((m for m in METHODS if np.isfinite(rows[m]["rms_px"])), key=lambda m: rows[m]["rms_px"])
    frames = len(run.images) if run.images else len(run.session.frames)
    unknowns = {"T_flange_camera": invert(X).tolist(), "T_base_target": Y.tolist()} if mount == "eye_in_hand" \
        else {"T_camera_base": X.tolist()}
    result = {"capture": str(args.capture), "mount": mount, "frames": frames,
              "frames_used": len(used), "frames_rejected": extra["frames_rejected"],
              "reprojection_rms_px": extra["reprojection_rms_px"], "corner_sigma_px": extra["corner_sigma_px"],
              "std_translation_mm": extra["std_translation_mm"], "std_rotation_deg": extra["std_rotation_deg"],
              "verdict": extra["verdict"], **unknowns,
              "held_out_frame_rms_px": rows, "best_opencv": best,
              "armsight_over_best_opencv": rows["armsight"]["rms_px"] / rows[best]["rms_px"],
              "board_spread_mm": {"median": float(np.median([1000 * t for t, _ in spread])),
                                  "max": float(max(1000 * t for t, _ in spread))},
              "board_spread_deg": {"median": float(np.degrees(np.median([r for _, r in spread]))),
                                   "max": float(np.degrees(max(r for _, r in spread)))},
              "board_spread_explained_by_detection_mm": float(np.median(explained))}
    result["board_spread_over_detection"] = result["board_spread_mm"]["median"] / \
        result["board_spread_explained_by_detection_mm"]
    print(f"{name}: {result['frames_used']} of {result['frames']} frames used, RMS {result['reprojection_rms_px']:.3f} "
          f"px, verdict {result['verdict']}, std {result['std_translation_mm']} mm")
    print("held-out frame RMS (px), leave one frame out:")
    for m, r in sorted(rows.items(), key=lambda kv: kv[1]["rms_px"]):
        print(f"  {m:14s} median {r['median_px']:.3f}  rms {r['rms_px']:.3f}")
    print(f"armsight / best OpenCV ({best}): {result['armsight_over_best_opencv']:.2f}; the board's pose in the "
          f"base frame over the frames: median {result['board_spread_mm']['median']:.2f} mm, "
          f"{result['board_spread_deg']['median']:.3f} deg; detection noise alone explains "
          f"{result['board_spread_explained_by_detection_mm']:.2f} mm ({result['board_spread_over_detection']:.2f}x)")
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{name}.json").write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
