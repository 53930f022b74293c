"""Why refine.py screens the closed-form starts with its own few Levenberg-Marquardt steps (``polish``).

refine() gets one start per OpenCV hand-eye method (7) and runs gtsam's Levenberg-Marquardt from the best
of them. "Best" needs each start's cost near its own minimum: ``polish`` (a few vectorised numpy LM steps)
gives that cheaply. The two ways to do without it, each compared with the shipped code on the same captures:

- ``raw``: no polish; the starts ranked by their raw (closed-form) cost, gtsam from the lowest;
- ``gtsam-all``: no polish; gtsam from every start, the lowest final cost kept (one solver, 7 solves).

Captures: the analytic ones tests/labeler/calibration/test_refine.py calibrates (same scenes, seeds and noise,
through its conftest helpers), then a harder grid (3, 4 and 6 poses, 1 and 3 px noise, ArUco and ChArUco,
fixed seeds) where the closed-form starts disagree. Per variant: T_camera_base error against the truth
(median and max mm, median deg), wrong basins (> 100 mm or > 10 deg, as benchmarks/handeye.py's failures),
results beyond calibrate's default reprojection limit (the CLI would refuse them), results that differ from
the shipped ones (> 1e-3 mm), and the mean time of one calibrate_observations. Captures whose lowest-cost
solution (gtsam-all's) is judged "degenerate" (an unobservable direction: the error along it is arbitrary,
whatever the start) are listed, not summarised.

    .venv/bin/python benchmarks/polish.py            # about 3 minutes (gtsam-all is the slow one)
    .venv/bin/python benchmarks/polish.py --quick    # the tests' captures and 2 seeds of the grid
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import armsight.labeler.calibration.refine as refine_module  # noqa: E402
from armsight.labeler.calibration.calibrate import CalibrateConfig, calibrate_observations  # noqa: E402
from armsight.labeler.calibration.synthetic import asymmetric_scene  # noqa: E402
from armsight.labeler.calibration.targets import shipped_spec  # noqa: E402
from armsight.labeler.kinematics import RobotModel  # noqa: E402
from armsight.labeler.robots import robot_spec  # noqa: E402
from armsight.labeler.transforms import pose_error  # noqa: E402
from tests.labeler.calibration.conftest import BIG_CHARUCO, CAMERA, observations, poses  # noqa: E402

VARIANTS = ("polish", "raw", "gtsam-all")
WRONG_MM, WRONG_DEG = 100.0, 10.0


@contextlib.contextmanager
def variant(name: str):
    """refine.py as shipped, or with polish() replaced by the raw cost of the start (and gtsam from all)."""
    polish, solve = refine_module.polish, refine_module._solve

    def raw_cost(obs, object_points, camera, start, sigma_px, k, iterations=15):
        return start, refine_module._robust_cost(obs, object_points, start.T_camera_base, start.T_flange_marker,
                                                 camera, sigma_px, k)

    def solve_all(obs, object_points, camera, starts, sigma_px, opts):
        return solve(obs, object_points, camera, starts, sigma_px, replace(opts, n_starts=len(starts)))

    try:
        if name != "polish":
            refine_module.polish = raw_cost
        if name == "gtsam-all":
            refine_module._solve = solve_all
        yield
    finally:
        refine_module.polish, refine_module._solve = polish, solve


def test_captures(scenes: dict, model: RobotModel) -> list[tuple[str, str, list]]:
    """(name, scene, observations) of the captures test_refine.py calibrates with the default options."""
    aruco, charuco = scenes["aruco"], scenes["charuco"]
    out = [("exact recovery, aruco", "aruco", observations(aruco, poses(aruco, 8, seed=21)[1], 0.0, seed=0)),
           ("exact recovery, charuco", "charuco", observations(charuco, poses(charuco, 8, seed=21)[1], 0.0, seed=0)),
           ("noisy recovery", "aruco", observations(aruco, poses(aruco, 15, seed=3)[1], 0.5, seed=4)),
           ("frame order", "charuco", observations(charuco, poses(charuco, 8, seed=13)[1], 0.5, seed=14)),
           ("few noisy poses", "aruco", observations(aruco, poses(aruco, 5, seed=40)[1], 1.0, seed=41)),
           ("non-convergence capture", "aruco", observations(aruco, poses(aruco, 6, seed=50)[1], 0.5, seed=51)),
           ("intrinsics capture", "charuco", observations(charuco, poses(charuco, 12, seed=60)[1], 0.0, seed=61))]
    qs, Ts = poses(aruco, 12, seed=8)
    bad = qs.copy()
    bad[5, 1] += np.radians(3.0)
    out.append(("wrong joint reading", "aruco",
                observations(aruco, np.array([model.fk(q).T_base_flange for q in bad]), 0.3, seed=9, corners_from=Ts)))
    qs, Ts = poses(charuco, 10, seed=70)
    read = qs + np.random.default_rng(71).normal(0, np.radians(0.1), qs.shape)
    out.append(("joint noise, plain", "charuco",
                observations(charuco, np.array([model.fk(q).T_base_flange for q in read]), 0.1, seed=72,
                             corners_from=Ts)))
    q0 = poses(aruco, 1, seed=30)[0][0]
    one_axis = [model.fk(q0 + np.array([0, 0, 0, 0, 0, d])).T_base_flange
                for d in np.radians([-40, -25, -10, 5, 20, 35])]
    out.append(("rotation about one axis", "aruco", observations(aruco, np.array(one_axis), 0.2, seed=1)))
    q0 = poses(aruco, 1, seed=31)[0][0]
    rng = np.random.default_rng(2)
    barely = [model.fk(q0 + rng.normal(0, np.radians(0.3), 6)).T_base_flange for _ in range(6)]
    out.append(("marker barely moves", "aruco", observations(aruco, np.array(barely), 0.2, seed=1)))
    return out


def grid_captures(scenes: dict, seeds: int) -> list[tuple[str, str, list]]:
    out = []
    for kind in ("aruco", "charuco"):
        scene = scenes[kind]
        for n in (3, 4, 6):
            for noise in (1.0, 3.0):
                for s in range(seeds):
                    obs = observations(scene, poses(scene, n, seed=100 + s)[1], noise, seed=200 + s)
                    out.append((f"{kind} {n} poses {noise:g} px seed {s}", kind, obs))
    return out


def run(scene, obs) -> dict:
    t0 = time.perf_counter()
    try:
        r = calibrate_observations(obs, scene.spec, scene.camera, CalibrateConfig(max_rms_px=1e9))
    except Exception as exc:                        # noqa: BLE001 (a variant that fails is a result)
        return {"error": str(exc).splitlines()[0], "s": time.perf_counter() - t0}
    dt, dr = pose_error(r.calibration.T_camera_base, scene.T_camera_base)
    return {"mm": dt * 1000, "deg": float(np.degrees(dr)), "rms_px": r.refined.rms_px, "start": r.refined.start,
            "verdict": r.verdict.verdict, "s": time.perf_counter() - t0}


def summary(results: list[dict[str, dict]]) -> list[str]:
    limit = CalibrateConfig().max_rms_px
    lines = [f"{'variant':<10} {'median mm':>10} {'max mm':>9} {'median deg':>11} {'wrong basin':>12} "
             f"{'> RMS limit':>12} {'differs':>8} {'failed':>7} {'s / calib':>10}"]
    for v in VARIANTS:
        ok = [r[v] for r in results if "mm" in r[v]]
        mm = np.array([r["mm"] for r in ok])
        deg = np.array([r["deg"] for r in ok])
        wrong = int(np.sum((mm > WRONG_MM) | (deg > WRONG_DEG)))
        differs = sum(1 for r in results if "mm" in r[v] and "mm" in r["polish"]
                      and abs(r[v]["mm"] - r["polish"]["mm"]) > 1e-3)
        refused = sum(1 for r in ok if r["rms_px"] > limit)
        failed = sum(1 for r in results if "error" in r[v])
        secs = np.mean([r[v]["s"] for r in results])
        lines.append(f"{v:<10} {np.median(mm):>10.4f} {mm.max():>9.2f} {np.median(deg):>11.5f} "
                     f"{wrong:>5} of {len(results):<4} {refused:>12} {differs:>8} {failed:>7} {secs:>10.3f}")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the tests' captures and 2 seeds of the grid")
    args = ap.parse_args(argv)
    import cv2

    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)   # Tsai's "not enough motion" on 3 poses
    model = RobotModel(robot_spec("ur5"))
    scenes = {"aruco": asymmetric_scene(model, CAMERA, shipped_spec("aruco"), distance_m=1.0),
              "charuco": asymmetric_scene(model, CAMERA, BIG_CHARUCO, distance_m=1.0)}
    groups = {"tests/labeler/calibration/test_refine.py captures": test_captures(scenes, model),
              "harder grid (3-6 poses, 1-3 px)": grid_captures(scenes, 2 if args.quick else 5)}
    for title, captures in groups.items():
        results, degenerate = [], []
        for name, kind, obs in captures:
            row = {}
            for v in VARIANTS:                        # interleaved, so load on the machine hits all alike
                with variant(v):
                    row[v] = run(scenes[kind], obs)
            if row["gtsam-all"].get("verdict") == "degenerate":     # judged at the lowest-cost solution
                degenerate.append(f"  degenerate, not summarised: {name}: " + "; ".join(
                    f"{v} {row[v].get('mm', np.nan):.1f} mm" for v in VARIANTS))
                continue
            results.append(row)
            if any(abs(row[v].get("mm", np.inf) - row["polish"].get("mm", np.inf)) > 1e-3 for v in VARIANTS[1:]):
                print(f"  {name}: " + "; ".join(
                    f"{v} {row[v]['mm']:.1f} mm ({row[v]['start']}, RMS {row[v]['rms_px']:.2f} px)" if "mm" in row[v]
                    else f"{v} failed: {row[v]['error']}" for v in VARIANTS))
        if degenerate:
            print("\n".join(degenerate))
        print(f"{title}: {len(results)} captures")
        print("\n".join(summary(results)) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
