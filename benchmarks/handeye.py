"""Hand-eye accuracy benchmark: OpenCV's closed-form methods vs armsight on identical synthetic captures.

Analytic corner projections of a marker on a UR5's flange (Kinect v2 intrinsics, deliberately asymmetric
T_camera_base and T_flange_marker) with Gaussian pixel noise, over a grid of noise levels and pose counts,
fixed seeds; plus rendered captures (the marker warped into images and detected, see
labeler/calibration/synthetic.py). For each method: median and 95th-percentile translation (mm) and
geodesic rotation (deg) error of the camera pose, failure rate (exception, or > 100 mm / 10 deg), runtime.
Also the Cramer-Rao bound (Fisher information at the truth), armsight's error relative to it, and the
honesty of armsight's reported covariance (RMS of error/std per axis, mean NEES; 6 is ideal).

``--mount eye-in-hand``: the camera on the flange (``T_flange_camera``, a bracket off its axis), the target fixed
on the table (``T_base_target``), views 0.3-0.7 m from it solved for the joints; the camera pose judged is
``T_flange_camera``. Either mount also gets an "inputs" table: the whole calibrate path
(calibrate_observations) at 0.5 px with 20 poses, the flange poses from joint readings through forward
kinematics (joints.csv's 9 decimals) or read back from a poses.csv.

    .venv/bin/python benchmarks/handeye.py --quick      # ~1 minute: 3 noise levels x 2 pose counts x 6 trials
    .venv/bin/python benchmarks/handeye.py              # the full grid (5 x 4 x 30 trials), a few minutes
    .venv/bin/python benchmarks/handeye.py --quick --mount eye-in-hand --out out/bench_eih

Writes OUT/handeye.json, OUT/handeye.md (the tables) and OUT/handeye.png (default OUT: out/bench).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from armsight.labeler.calibration.calibrate import CalibrateConfig, calibrate_observations  # noqa: E402
from armsight.labeler.calibration.handeye import METHODS, closed_form_starts, pnp_pose  # noqa: E402
from armsight.labeler.calibration.mount import EYE_IN_HAND, MOUNTS, chain_pose  # noqa: E402
from armsight.labeler.calibration.quality import readable_covariance  # noqa: E402
from armsight.labeler.calibration.refine import FrameObservation, RefineOptions, information_matrix, refine  # noqa: E402
from armsight.labeler.calibration.synthetic import (  # noqa: E402
    asymmetric_hand_scene,
    asymmetric_scene,
    project_corners,
    render_marker_image,
    sample_configs,
)
from armsight.labeler.calibration.targets import MarkerDetector, MarkerSpec, shipped_spec  # noqa: E402
from armsight.labeler.camera import preset  # noqa: E402
from armsight.labeler.flange_poses import read_flange_poses, write_flange_poses  # noqa: E402
from armsight.labeler.kinematics import RobotModel  # noqa: E402
from armsight.labeler.robots import robot_spec  # noqa: E402
from armsight.labeler.transforms import invert, pose_error, rotvec_from_matrix  # noqa: E402

FAIL_MM, FAIL_DEG = 100.0, 10.0
ARMSIGHT = "armsight"


def camera_pose(mount: str, X: np.ndarray) -> np.ndarray:
    """The camera pose judged: T_camera_base (= X) for a fixed camera, T_flange_camera (= inv(X)) on the hand."""
    return invert(X) if mount == EYE_IN_HAND else X


def crb_and_nees(scene, obs, noise_px: float, X_est: np.ndarray, covariance: np.ndarray | None) -> dict:
    """The Cramer-Rao bound of the camera pose (RMS over axes, mm and deg) at the truth, and the NEES and
    z-scores of the estimate's X against its reported covariance (the same body tangent)."""
    out = {}
    points = scene.spec.object_points()
    if noise_px > 0:
        info = information_matrix(scene.X, scene.Y, [chain_pose(scene.mount, o.T_base_flange) for o in obs],
                                  [points[o.ids] for o in obs], scene.camera, noise_px)
        crb = readable_covariance(np.linalg.inv(info), scene.X, scene.Y, scene.mount)
        out["crb_mm"] = float(np.sqrt(np.trace(crb[3:6, 3:6])) * 1000)
        out["crb_deg"] = float(np.degrees(np.sqrt(np.trace(crb[0:3, 0:3]))))
    if covariance is not None:
        # error in the same tangent as the covariance: X_true = X_est Exp(xi), xi body [rot, trans]
        dX = invert(X_est) @ scene.X
        xi = np.concatenate([rotvec_from_matrix(dX[:3, :3]), dX[:3, 3]])
        C = covariance[:6, :6]
        out["nees"] = float(xi @ np.linalg.solve(C, xi))
        out["z"] = (xi / np.sqrt(np.diag(C))).tolist()
    return out


def run_trial(scene, n_poses: int, noise_px: float, seed: int, rendered: bool = False) -> dict:
    """Every method on one capture; errors of the camera pose, runtimes, CRB and armsight's covariance check."""
    rng = np.random.default_rng(seed)
    _, Ts = sample_configs(scene, n_poses, rng)
    obs = []
    detector = MarkerDetector(scene.spec) if rendered else None
    for i, T in enumerate(Ts):
        if rendered:
            det = detector.detect(render_marker_image(scene, T, noise_grey=2.0, rng=rng))
            if det.reason:
                continue
            ids, uv = det.ids, det.uv_px
        else:
            ids, uv = project_corners(scene, T, noise_px, rng)
        T_cm = pnp_pose(scene.spec, ids, uv, scene.camera)
        if T_cm is not None:
            obs.append(FrameObservation(i, T, ids, uv, T_cm, mount=scene.mount))
    out = {"errors": {}, "runtime_s": {}}
    if len(obs) < 3:
        return out
    A = np.array([o.T_chain for o in obs])
    T_cm = np.array([o.T_camera_marker for o in obs])
    true = camera_pose(scene.mount, scene.X)
    for m in METHODS:
        t0 = time.perf_counter()
        starts, _ = closed_form_starts(A, T_cm, (m,))
        out["runtime_s"][m] = time.perf_counter() - t0
        out["errors"][m] = _errors(camera_pose(scene.mount, starts[m].X), true) if m in starts else (np.inf, np.inf)
    t0 = time.perf_counter()
    starts, _ = closed_form_starts(A, T_cm)
    try:
        res = refine(obs, scene.spec.object_points(), scene.camera, starts, RefineOptions())
    except ValueError:
        out["errors"][ARMSIGHT] = (np.inf, np.inf)
        return out
    out["runtime_s"][ARMSIGHT] = time.perf_counter() - t0
    out["errors"][ARMSIGHT] = _errors(camera_pose(scene.mount, res.X), true)
    used = [o for o in obs if o.frame in set(res.used)]
    out.update(crb_and_nees(scene, used, 0.0 if rendered else noise_px, res.X, res.covariance))
    return out


def inputs_trial(scene, inputs: str, n_poses: int, noise_px: float, seed: int) -> dict:
    """The calibrate path (calibrate_observations: canonical order, starts, refinement, verdict) on one analytic
    capture whose flange poses come from joint readings (FK of joints.csv's 9 decimals) or a poses.csv."""
    rng = np.random.default_rng(seed)
    qs, Ts = sample_configs(scene, n_poses, rng)
    if inputs == "joints":
        read = {i: scene.robot.fk(np.round(q, 9)).T_base_flange for i, q in enumerate(qs)}
    else:
        with tempfile.TemporaryDirectory() as tmp:
            read = read_flange_poses(write_flange_poses(Path(tmp) / "poses.csv", dict(enumerate(Ts))))
    obs = []
    for i, T in enumerate(Ts):
        ids, uv = project_corners(scene, T, noise_px, rng)
        obs.append(FrameObservation(i, read[i], ids, uv, pnp_pose(scene.spec, ids, uv, scene.camera)))
    t0 = time.perf_counter()
    run = calibrate_observations(obs, scene.spec, scene.camera, CalibrateConfig(mount=scene.mount))
    seconds = time.perf_counter() - t0
    res = run.refined
    used = [o for o in run.observations if o.frame in set(res.used)]
    out = {"errors": {ARMSIGHT: _errors(camera_pose(scene.mount, res.X), camera_pose(scene.mount, scene.X))},
           "runtime_s": {ARMSIGHT: seconds}, "verdict": run.calibration.extra["verdict"]}
    out.update(crb_and_nees(scene, used, noise_px, res.X, res.covariance))
    return out


def _errors(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    dt, dr = pose_error(T_est, T_true)
    return dt * 1000, float(np.degrees(dr))


def summarise(trials: list[dict]) -> dict:
    methods = list(METHODS) + [ARMSIGHT]
    s = {}
    for m in methods:
        e = np.array([t["errors"][m] for t in trials if m in t["errors"]], dtype=float)
        if len(e) == 0:
            continue
        fail = ~np.isfinite(e[:, 0]) | (e[:, 0] > FAIL_MM) | (e[:, 1] > FAIL_DEG)
        rt = [t["runtime_s"][m] for t in trials if m in t["runtime_s"]]
        s[m] = {"median_mm": float(np.median(e[:, 0])), "p95_mm": float(np.percentile(e[:, 0], 95, method="nearest")),
                "median_deg": float(np.median(e[:, 1])), "p95_deg": float(np.percentile(e[:, 1], 95, method="nearest")),
                "rms_mm": float(np.sqrt(np.mean(e[np.isfinite(e[:, 0]), 0] ** 2))),
                "failure_rate": float(fail.mean()), "runtime_ms": float(np.median(rt) * 1000) if rt else None,
                "trials": int(len(e))}
    crb = [t["crb_mm"] for t in trials if "crb_mm" in t]
    if crb:
        s["crb"] = {"rms_mm": float(np.sqrt(np.mean(np.square(crb)))),
                    "rms_deg": float(np.sqrt(np.mean(np.square([t["crb_deg"] for t in trials if "crb_deg" in t]))))}
        a = s.get(ARMSIGHT)
        if a:
            rot = np.array([t["errors"][ARMSIGHT][1] for t in trials if "crb_deg" in t])
            s["crb"]["armsight_over_crb_mm"] = a["rms_mm"] / s["crb"]["rms_mm"]
            s["crb"]["armsight_over_crb_deg"] = float(np.sqrt(np.mean(rot ** 2))) / s["crb"]["rms_deg"]
    z = np.array([t["z"] for t in trials if "z" in t])
    if len(z):
        s["honesty"] = {"rms_z_rotation": float(np.sqrt(np.mean(z[:, :3] ** 2))),
                        "rms_z_translation": float(np.sqrt(np.mean(z[:, 3:] ** 2))),
                        "mean_nees": float(np.mean([t["nees"] for t in trials if "nees" in t]))}
    return s


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small grid, few trials (about a minute)")
    ap.add_argument("--trials", type=int, default=None, help="trials per cell (default 30, quick 6)")
    ap.add_argument("--input-trials", type=int, default=30, help="trials per input in the joints-vs-poses table")
    ap.add_argument("--marker", default="aruco", help="aruco or charuco")
    ap.add_argument("--mount", default="eye-to-hand", choices=[m.replace("_", "-") for m in MOUNTS],
                    help="eye-to-hand: a fixed camera; eye-in-hand: the camera on the flange, the target fixed")
    ap.add_argument("--out", type=Path, default=Path("out/bench"))
    args = ap.parse_args(argv)
    mount = args.mount.replace("-", "_")
    noises = [0.0, 0.5, 2.0] if args.quick else [0.0, 0.25, 0.5, 1.0, 2.0]
    pose_counts = [10, 20] if args.quick else [5, 10, 20, 40]
    trials = args.trials or (6 if args.quick else 30)
    render_trials = 3 if args.quick else 10

    model = RobotModel(robot_spec("ur5"))
    camera = preset("kinect_v2")
    spec = shipped_spec(args.marker)

    def make_scene(sp, distance_m):
        if mount == EYE_IN_HAND:
            return asymmetric_hand_scene(model, camera, sp)
        return asymmetric_scene(model, camera, sp, distance_m=distance_m)

    scene = make_scene(spec, 1.4)
    cells = {}
    t_start = time.time()
    for ni, noise in enumerate(noises):
        for pi, n in enumerate(pose_counts):
            results = [run_trial(scene, n, noise, seed=10000 * ni + 100 * pi + k) for k in range(trials)]
            cells[f"{noise}px_{n}poses"] = {"noise_px": noise, "poses": n, **summarise(results)}
            print(f"  {noise:4.2f} px {n:2d} poses: armsight median "
                  f"{cells[f'{noise}px_{n}poses'][ARMSIGHT]['median_mm']:.3f} mm "
                  f"({time.time() - t_start:.0f} s)", file=sys.stderr)
    # rendered captures: the marker warped into Kinect-size images and detected (a ChArUco board and ArUco)
    rendered = {}
    board = MarkerSpec("charuco", "DICT_5X5_100", squares_x=5, squares_y=7, square_m=0.04, marker_m=0.03)
    for name, sp, dist in (("aruco 100 mm", shipped_spec("aruco"), 1.0), ("charuco 5x7 40 mm", board, 0.9)):
        sc = make_scene(sp, dist)
        results = [run_trial(sc, 20, 0.0, seed=900 + k, rendered=True) for k in range(render_trials)]
        rendered[name] = summarise(results)
    # the calibrate path from either input, at the goal's 0.5 px and 20 poses
    input_trials = args.input_trials
    by_inputs = {}
    for inputs in ("joints", "poses"):
        results = [inputs_trial(scene, inputs, 20, 0.5, seed=5000 + k) for k in range(input_trials)]
        by_inputs[inputs] = {**summarise(results), "good_fraction": float(np.mean([r["verdict"] == "good"
                                                                                    for r in results]))}
        print(f"  inputs {inputs}: armsight median {by_inputs[inputs][ARMSIGHT]['median_mm']:.3f} mm "
              f"({time.time() - t_start:.0f} s)", file=sys.stderr)
    report = {"mount": mount, "camera": camera.to_json(), "marker": spec.to_json(), "trials_per_cell": trials,
              "cells": cells, "rendered_20_poses": rendered, "inputs_0.5px_20poses": by_inputs,
              "input_trials": input_trials, "seconds": time.time() - t_start}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "handeye.json").write_text(json.dumps(report, indent=1) + "\n")
    md = render_markdown(report, noises, pose_counts)
    (args.out / "handeye.md").write_text(md)
    plot(report, noises, pose_counts, args.out / "handeye.png")
    print(md)
    print(f"wrote {args.out}/handeye.json, handeye.md, handeye.png ({report['seconds']:.0f} s)")
    return 0


def render_markdown(report: dict, noises, pose_counts) -> str:
    pose = "T_flange_camera" if report.get("mount") == EYE_IN_HAND else "T_camera_base"
    lines = [f"{pose} error ({report.get('mount', 'eye_to_hand')}), {report['trials_per_cell']} trials per cell; "
             "best OpenCV = lowest median",
             "", "| noise px | poses | best OpenCV | its median / p95 mm | armsight median / p95 mm | "
             "x best | armsight median / p95 deg | fail % (best / armsight) | CRB mm | armsight / CRB | "
             "RMS err/std rot, trans | NEES | ms (armsight) |", "|" + "---|" * 13]
    for noise in noises:
        for n in pose_counts:
            c = report["cells"][f"{noise}px_{n}poses"]
            best = min(METHODS, key=lambda m: c[m]["median_mm"] if m in c else np.inf)
            a, b = c[ARMSIGHT], c[best]
            crb, hon = c.get("crb", {}), c.get("honesty", {})
            lines.append(
                f"| {noise:g} | {n} | {best} | {b['median_mm']:.3g} / {b['p95_mm']:.3g} | {a['median_mm']:.3g} / "
                f"{a['p95_mm']:.3g} | {a['median_mm'] / max(b['median_mm'], 1e-12):.2f} | {a['median_deg']:.3g} / "
                f"{a['p95_deg']:.3g} | {100 * b['failure_rate']:.0f} / {100 * a['failure_rate']:.0f} | "
                + (f"{crb['rms_mm']:.3g} | {crb['armsight_over_crb_mm']:.2f} | " if crb else "- | - | ")
                + (f"{hon['rms_z_rotation']:.2f}, {hon['rms_z_translation']:.2f} | {hon['mean_nees']:.1f} | "
                   if hon and noise > 0 else "- | - | ")
                + f"{a['runtime_ms']:.0f} |")
    lines += ["", "Every method at 1 px (or the largest noise below it), median / p95 mm, fail %:", "",
              "| poses | " + " | ".join(list(METHODS) + [ARMSIGHT]) + " |", "|" + "---|" * (len(METHODS) + 2)]
    ref = max([x for x in noises if x <= 1.0])
    for n in pose_counts:
        c = report["cells"][f"{ref}px_{n}poses"]
        lines.append(f"| {n} | " + " | ".join(
            f"{c[m]['median_mm']:.3g} / {c[m]['p95_mm']:.3g} ({100 * c[m]['failure_rate']:.0f} %)" if m in c else "-"
            for m in list(METHODS) + [ARMSIGHT]) + " |")
    lines += ["", "Rendered captures (marker warped into 512x424 images and detected), 20 poses:", "",
              "| target | best OpenCV median mm | armsight median / p95 mm | armsight median deg | "
              "RMS err/std rot, trans |", "|---|---|---|---|---|"]
    for name, c in report["rendered_20_poses"].items():
        if ARMSIGHT not in c:
            continue
        best = min((m for m in METHODS if m in c), key=lambda m: c[m]["median_mm"])
        hon = c.get("honesty", {})
        lines.append(f"| {name} | {c[best]['median_mm']:.3g} ({best}) | {c[ARMSIGHT]['median_mm']:.3g} / "
                     f"{c[ARMSIGHT]['p95_mm']:.3g} | {c[ARMSIGHT]['median_deg']:.3g} | "
                     + (f"{hon['rms_z_rotation']:.2f}, {hon['rms_z_translation']:.2f} |" if hon else "- |"))
    lines += ["", f"The calibrate path from either input, 0.5 px, 20 poses, {report['input_trials']} trials "
              f"({pose}; NEES of its 6 dof, 6 is ideal):", "",
              "| inputs | median / p95 mm | median / p95 deg | CRB mm, deg (RMS) | armsight / CRB mm, deg | "
              "RMS err/std rot, trans | mean NEES | verdict good |", "|---|---|---|---|---|---|---|---|"]
    for inputs, c in report["inputs_0.5px_20poses"].items():
        a, crb, hon = c[ARMSIGHT], c.get("crb", {}), c.get("honesty", {})
        lines.append(f"| {inputs} | {a['median_mm']:.3g} / {a['p95_mm']:.3g} | {a['median_deg']:.3g} / "
                     f"{a['p95_deg']:.3g} | {crb['rms_mm']:.3g}, {crb['rms_deg']:.3g} | "
                     f"{crb['armsight_over_crb_mm']:.2f}, {crb['armsight_over_crb_deg']:.2f} | "
                     f"{hon['rms_z_rotation']:.2f}, {hon['rms_z_translation']:.2f} | {hon['mean_nees']:.1f} | "
                     f"{100 * c['good_fraction']:.0f} % |")
    return "\n".join(lines) + "\n"


def plot(report: dict, noises, pose_counts, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    n_ref = 20 if 20 in pose_counts else pose_counts[-1]
    xs = [x for x in noises if x > 0]
    for m in list(METHODS) + [ARMSIGHT]:
        ys = [report["cells"][f"{x}px_{n_ref}poses"][m]["median_mm"] for x in xs]
        axes[0].plot(xs, ys, "o-" if m == ARMSIGHT else ".--", lw=2.5 if m == ARMSIGHT else 1, label=m)
    axes[0].plot(xs, [report["cells"][f"{x}px_{n_ref}poses"]["crb"]["rms_mm"] for x in xs], "k:", label="CRB (RMS)")
    axes[0].set(xscale="log", yscale="log", xlabel="corner noise (px)", ylabel="median translation error (mm)",
                title=f"{n_ref} poses")
    ref = max([x for x in noises if 0 < x <= 1.0])
    for m in list(METHODS) + [ARMSIGHT]:
        ys = [report["cells"][f"{ref}px_{n}poses"][m]["median_mm"] for n in pose_counts]
        axes[1].plot(pose_counts, ys, "o-" if m == ARMSIGHT else ".--", lw=2.5 if m == ARMSIGHT else 1, label=m)
    axes[1].plot(pose_counts, [report["cells"][f"{ref}px_{n}poses"]["crb"]["rms_mm"] for n in pose_counts], "k:",
                 label="CRB (RMS)")
    axes[1].set(xscale="log", yscale="log", xlabel="poses", ylabel="median translation error (mm)",
                title=f"{ref:g} px corner noise")
    axes[1].legend(fontsize=7)
    pose = "T_flange_camera" if report.get("mount") == EYE_IN_HAND else "T_camera_base"
    fig.suptitle(f"{pose} error: OpenCV closed forms vs armsight (UR5, Kinect v2, {report['marker']['kind']})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
