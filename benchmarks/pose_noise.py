"""Calibration from noisy flange poses (poses.csv input): treating them as exact against modelling their
noise (``calibrate --pose-noise-deg/--pose-noise-mm``), on synthetic captures with known truth.

Analytic corner projections of a ChArUco board on a UR5's flange (Kinect v2 intrinsics, asymmetric
T_camera_base and T_flange_marker, 0.5 px corner noise), the flange poses perturbed by a random body-frame
rotation and translation of the given sigmas (what a controller's logged tool pose carries), fixed seeds.
Per setting: median translation (mm) and rotation (deg) error of T_camera_base, and the honesty of the
reported covariance (mean NEES over trials; 6 is ideal, far above 6 means the reported std is too small).

    .venv/bin/python benchmarks/pose_noise.py [--trials 20] [--poses 15]

Writes benchmarks/results/pose_noise/pose_noise.json and prints a table.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from armsight.labeler.calibration.calibrate import CalibrateConfig, calibrate_observations
from armsight.labeler.calibration.handeye import pnp_pose
from armsight.labeler.calibration.refine import FrameObservation
from armsight.labeler.calibration.synthetic import asymmetric_scene, project_corners, sample_configs
from armsight.labeler.calibration.targets import MarkerSpec
from armsight.labeler.camera import preset
from armsight.labeler.kinematics import RobotModel
from armsight.labeler.robots import robot_spec
from armsight.labeler.transforms import invert, make_transform, matrix_from_rotvec, pose_error, rotvec_from_matrix

RESULTS = Path(__file__).resolve().parent / "results" / "pose_noise"
BOARD = MarkerSpec("charuco", "DICT_5X5_100", squares_x=5, squares_y=7, square_m=0.04, marker_m=0.03)
NOISE_PX = 0.5
SIGMAS = ((0.0, 0.0), (0.02, 0.2), (0.05, 0.5), (0.1, 1.0))     # (deg, mm) of the logged poses


def trial(scene, n_poses: int, sigma_deg: float, sigma_mm: float, seed: int, modelled: bool) -> dict | None:
    """One capture with noisy flange poses, calibrated treating them as exact or with their noise modelled."""
    rng = np.random.default_rng(seed)
    _, Ts = sample_configs(scene, n_poses, rng)
    obs = []
    for i, T in enumerate(Ts):
        ids, uv = project_corners(scene, T, NOISE_PX, rng)
        T_cm = pnp_pose(scene.spec, ids, uv, scene.camera)
        noisy = T @ make_transform(matrix_from_rotvec(rng.normal(0, np.radians(sigma_deg), 3)),
                                   rng.normal(0, sigma_mm / 1000.0, 3))
        if T_cm is not None:
            obs.append(FrameObservation(i, noisy, ids, uv, T_cm))
    config = CalibrateConfig(max_rms_px=50.0)
    if modelled:
        config = replace(config, pose_noise_deg=sigma_deg, pose_noise_mm=sigma_mm)
    try:
        run = calibrate_observations(obs, scene.spec, scene.camera, config, pose_noise=modelled)
    except Exception as exc:  # noqa: BLE001 (a failed trial is counted, not fatal)
        return {"failed": str(exc)}
    T = run.refined.X
    dt, dr = pose_error(T, scene.T_camera_base)
    out = {"error_mm": dt * 1000.0, "error_deg": float(np.degrees(dr))}
    C = run.refined.covariance
    if C is not None:
        dX = invert(T) @ scene.T_camera_base
        xi = np.concatenate([rotvec_from_matrix(dX[:3, :3]), dX[:3, 3]])
        out["nees"] = float(xi @ np.linalg.solve(C[:6, :6], xi))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--poses", type=int, default=15)
    args = ap.parse_args()
    model = RobotModel(robot_spec("ur5"))
    scene = asymmetric_scene(model, preset("kinect_v2"), BOARD, distance_m=1.2)
    rows = []
    for sigma_deg, sigma_mm in SIGMAS:
        for modelled in ((False, True) if sigma_deg > 0 else (False,)):
            results = [trial(scene, args.poses, sigma_deg, sigma_mm, seed, modelled) for seed in range(args.trials)]
            ok = [r for r in results if r and "failed" not in r]
            nees = [r["nees"] for r in ok if "nees" in r]
            rows.append({"pose_sigma_deg": sigma_deg, "pose_sigma_mm": sigma_mm,
                         "poses": "modelled (--pose-noise-*)" if modelled else "taken as exact",
                         "trials": len(results), "failed": len(results) - len(ok),
                         "error_mm_median": float(np.median([r["error_mm"] for r in ok])) if ok else None,
                         "error_deg_median": float(np.median([r["error_deg"] for r in ok])) if ok else None,
                         "nees_mean": float(np.mean(nees)) if nees else None})
    print(f"{args.poses} poses, corner noise {NOISE_PX} px, {args.trials} trials each (NEES: 6 is honest)")
    print("| pose noise (deg / mm) | poses | error median (mm) | error median (deg) | mean NEES | failed |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['pose_sigma_deg']:g} / {r['pose_sigma_mm']:g} | {r['poses']} | {r['error_mm_median']:.3f} | "
              f"{r['error_deg_median']:.4f} | {r['nees_mean']:.1f} | {r['failed']} |")
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "pose_noise.json").write_text(json.dumps({"poses": args.poses, "trials": args.trials,
                                                         "noise_px": NOISE_PX, "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
