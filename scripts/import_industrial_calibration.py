"""A ros-industrial/industrial_calibration hand-eye data set as an armsight calibration capture.

    .venv/bin/python scripts/import_industrial_calibration.py REPO/examples/data/test_set_charuco OUT

Their layout: ``cal_data.yaml`` (the images and pose files, a ``target_finder`` ChArUco or modified circle
grid spec, ``intrinsics`` fx, fy, cx, cy; no distortion given; ``static_camera``), ``poses/N.yaml`` (x, y, z,
qx, qy, qz, qw: the robot's tool pose in its base frame, what armsight calls ``T_base_flange``),
``images/N.png``. Ours: ``session.json`` (camera, marker, and ``"mount": "eye_in_hand"`` where their camera is
not static), ``poses.csv``, ``rgb/NNNNNN.png`` (docs/formats.md). Their circle grid spec has no circle sizes:
the printed target's label gives small circles half the spacing across and the big one the spacing (they
matter only to draw the target). The data is Apache-2.0 (their LICENSE); it is not copied into this
repository: import it from a clone of theirs (``examples/data/test_set_charuco``, ``test_set_10x10``).
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import sys
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from armsight.labeler.flange_poses import write_flange_poses
from armsight.labeler.transforms import make_transform

DICTIONARIES = {10: "DICT_6X6_250", 0: "DICT_4X4_50", 1: "DICT_4X4_100", 2: "DICT_4X4_250", 4: "DICT_5X5_50",
                5: "DICT_5X5_100", 6: "DICT_5X5_250", 8: "DICT_6X6_50", 9: "DICT_6X6_100"}


def flat_yaml(text: str) -> dict[str, str]:
    """``key: value`` lines (the last of a repeated key wins; comments and nesting ignored): enough for their
    pose files and the scalar blocks of cal_data.yaml (no PyYAML needed)."""
    out = {}
    for line in text.splitlines():
        m = re.match(r"^\s*([A-Za-z_]+):\s*([^#]+?)\s*(#.*)?$", line)
        if m:
            out[m.group(1)] = m.group(2)
    return out


def block(text: str, name: str) -> dict[str, str]:
    """The indented ``key: value`` lines under the top-level ``name:`` of cal_data.yaml."""
    m = re.search(rf"^{name}:\s*\n((?:[ \t]+.*\n?)+)", text, re.M)
    if not m:
        raise SystemExit(f"cal_data.yaml has no '{name}' block")
    return flat_yaml(m.group(1))


def marker_of(finder: dict) -> dict:
    """Their ChArUco or modified circle grid target finder as our marker spec (session.json ``marker``)."""
    if finder.get("type") == "ModifiedCircleGridTargetFinder":
        spacing = float(finder["spacing"])
        return {"kind": "circle_grid", "rows": int(finder["rows"]), "cols": int(finder["cols"]),
                "spacing_m": spacing, "circle_m": spacing / 2, "big_circle_m": spacing}
    if finder.get("type") != "CharucoGridTargetFinder":
        raise SystemExit(f"only ChArUco and modified circle grid targets are imported, this one is "
                         f"{finder.get('type')}")
    return {"kind": "charuco", "dictionary": DICTIONARIES[int(finder["dictionary"])],
            "squares_x": int(finder["cols"]), "squares_y": int(finder["rows"]),
            "square_m": float(finder["chessboard_dim"]), "marker_m": float(finder["aruco_marker_dim"])}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("source", type=Path, help="their data set folder (with cal_data.yaml)")
    ap.add_argument("out", type=Path, help="the capture folder to write")
    args = ap.parse_args()
    text = (args.source / "cal_data.yaml").read_text()
    entries = re.findall(r"-\s*(pose|image):\s*(\S+)\s*\n\s*(pose|image):\s*(\S+)", text)
    cal = {"data": [{k1: v1, k2: v2} for k1, v1, k2, v2 in entries], "target_finder": block(text, "target_finder"),
           "intrinsics": block(text, "intrinsics"),
           "static_camera": flat_yaml(text).get("static_camera", "true") == "true"}
    if args.out.exists():
        shutil.rmtree(args.out)
    (args.out / "rgb").mkdir(parents=True)
    poses, size = {}, None
    for k, entry in enumerate(cal["data"]):
        pose = {k2: float(v) for k2, v in flat_yaml((args.source / entry["pose"]).read_text()).items()}
        q = np.array([pose["qx"], pose["qy"], pose["qz"], pose["qw"]], float)
        poses[k] = make_transform(Rotation.from_quat(q / np.linalg.norm(q)).as_matrix(),
                                  [pose["x"], pose["y"], pose["z"]])
        image = cv2.imread(str(args.source / entry["image"]), cv2.IMREAD_COLOR)
        if image is None:
            raise SystemExit(f"cannot read {args.source / entry['image']}")
        size = image.shape[1], image.shape[0]
        cv2.imwrite(str(args.out / "rgb" / f"{k:06d}.png"), image)
    write_flange_poses(args.out / "poses.csv", poses)
    intr = cal["intrinsics"]
    meta = {"camera": {"width": size[0], "height": size[1], "fx": float(intr["fx"]), "fy": float(intr["fy"]),
                       "cx": float(intr["cx"]), "cy": float(intr["cy"]), "distortion": [0.0] * 5},
            "marker": marker_of(cal["target_finder"]),
            **({} if cal["static_camera"] else {"mount": "eye_in_hand"}),
            "source": {"repository": "ros-industrial/industrial_calibration", "folder": str(args.source.name),
                       "licence": "Apache-2.0", "static_camera": bool(cal.get("static_camera", True))}}
    (args.out / "session.json").write_text(json.dumps(meta, indent=2) + "\n")
    print(f"wrote {len(poses)} frames to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
