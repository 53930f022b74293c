"""Make the real Panda recording in calibration_data/real/ctrnet_panda/ from the CtRNet ROS repository's data.

Source: github.com/tristinxie/ctrnet-robot-pose-estimation-ros at commit bcd1f6efd7ff61d7e88ed1d65e870dcebef6fdda,
``panda_dataset/panda_1/`` (``info.json`` and ``panda_1_f<N>.png``; MIT licence, see the folder's LICENSE and
PROVENANCE.md). The capture loop re-saved the latest (image, joints) pair at 30 Hz, so its 275 steps hold 47
distinct images, one joint vector each: one frame per distinct image, in capture order.

``info.json``: ``calibration_info.extrinsic`` = [[rx, ry, rz, tx, ty, tz]] (rotation vector, rad; translation, m)
with X_camera = R X_base + t (OpenCV optical frame), i.e. T_camera_base; ``calibration_info.intrinsic`` the 3x3 K
of the 320x240 images (no distortion recorded); ``steps[t].joint_angles`` panda_joint1..7 (rad).

    python scripts/import_ctrnet_panda.py RAW_DIR   # RAW_DIR holds info.json and the PNGs
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import cv2
import numpy as np

OUT = Path(__file__).resolve().parents[1] / "calibration_data" / "real" / "ctrnet_panda"
SOURCE = ("github.com/tristinxie/ctrnet-robot-pose-estimation-ros@bcd1f6efd7ff61d7e88ed1d65e870dcebef6fdda:"
          "panda_dataset/panda_1")


def main(raw: Path) -> None:
    info = json.loads((raw / "info.json").read_text())
    e = np.asarray(info["calibration_info"]["extrinsic"], float).reshape(6)
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(e[:3])[0]
    T[:3, 3] = e[3:]
    K = np.asarray(info["calibration_info"]["intrinsic"], float)
    seen, frames = set(), []
    for stamp in sorted(info["steps"], key=float):
        step = info["steps"][stamp]
        image = raw / step["img_file"]
        q = tuple(step["joint_angles"])
        if q in seen or not image.is_file():
            continue
        seen.add(q)
        frames.append((float(stamp), image, q))
    if (OUT / "rgb").exists():
        shutil.rmtree(OUT / "rgb")
    (OUT / "rgb").mkdir(parents=True)
    t0 = frames[0][0]
    rows = ["frame,stamp," + ",".join(f"q{i}" for i in range(7))]
    for i, (stamp, image, q) in enumerate(frames):
        shutil.copyfile(image, OUT / "rgb" / f"{i:06d}.png")
        rows.append(f"{i},{stamp - t0:.3f}," + ",".join(f"{v:.6f}" for v in q))
    (OUT / "joints.csv").write_text("\n".join(rows) + "\n")
    h, w = cv2.imread(str(frames[0][1])).shape[:2]
    session = {"robot": "panda", "camera": {"width": w, "height": h, "fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2],
                                            "cy": K[1, 2], "distortion": [0.0] * 5},
               "source": SOURCE, "note": "real photos, RGB only (no depth); one fixed Azure Kinect (colour "
               "camera scaled to 320x240); distortion not recorded"}
    (OUT / "session.json").write_text(json.dumps(session, indent=2) + "\n")
    calibration = {"T_camera_base": T.tolist(), "source": SOURCE,
                   "method": "the source's checkerboard camera-to-arm calibration (MATLAB, TBaseAA); its error "
                             "is not published"}
    (OUT / "calibration.json").write_text(json.dumps(calibration, indent=2) + "\n")
    print(f"wrote {len(frames)} frames to {OUT}")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
