"""benchmarks/learning_curve.py: a continued run's epochs shifted, the last-quarter rule, the plot written whole."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "benchmarks" / "learning_curve.py"


def _module():
    spec = importlib.util.spec_from_file_location("learning_curve", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _log(path: Path, joints_cm: list[float]) -> Path:
    lines = ["epoch,val_joint_error_median_cm,val_mask_iou"]
    lines += [f"{k + 1},{v},0.7" for k, v in enumerate(joints_cm)]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_last_quarter_tells_a_falling_curve_from_a_flat_one(tmp_path):
    lc = _module()
    falling = lc.read_curve(_log(tmp_path / "a.csv", [40 - k for k in range(20)]), offset=30)
    assert falling[0]["epoch"] == 31 and falling[-1]["epoch"] == 50
    q = lc.last_quarter(falling)
    assert q["epochs"] == "46-50" and q["change_cm"] == -4.0
    flat = lc.last_quarter(lc.read_curve(_log(tmp_path / "b.csv", [30.0] * 15 + [20.1, 19.9, 20.0, 20.05, 20.0])))
    assert abs(flat["change_cm"]) < 0.2 and flat["range_cm"] == (19.9, 20.1)


def test_the_script_writes_the_plot_and_names_a_missing_log(tmp_path):
    log = _log(tmp_path / "a.csv", [30.0, 25.0, 22.0, 21.0])
    out = tmp_path / "curve.png"
    done = subprocess.run([sys.executable, str(SCRIPT), f"run={log}@30", "--out", str(out)], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert out.stat().st_size > 1000 and "to epoch 34" in done.stdout
    assert not list(tmp_path.glob("*.tmp.png"))
    bad = subprocess.run([sys.executable, str(SCRIPT), f"run={tmp_path / 'none.csv'}", "--out", str(out)],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "none.csv: no such log" in bad.stderr and "Traceback" not in bad.stderr
