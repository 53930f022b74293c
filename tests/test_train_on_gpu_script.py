"""scripts/train_on_gpu.sh at toy size on the CPU (TINY=1): corpus, training, and only the three files back."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "train_on_gpu.sh"


def run(out: Path, work: Path, **env) -> subprocess.CompletedProcess:
    armsight = Path(sys.executable).with_name("armsight")
    return subprocess.run(["bash", str(SCRIPT), str(out)], capture_output=True, text=True, timeout=600,
                          env={**os.environ, "TINY": "1", "WORKERS": "2", "ENCODER": "small", "WORK": str(work),
                               "ARMSIGHT": str(armsight), **env})


def test_a_tiny_run_brings_back_the_checkpoint_config_and_log_only(tmp_path):
    out, work = tmp_path / "back", tmp_path / "work"
    res = run(out, work)
    assert res.returncode == 0, res.stderr[-2000:]
    assert sorted(p.name for p in out.iterdir()) == ["checkpoint.pt", "config.json", "log.csv"]
    config = json.loads((out / "config.json").read_text())["train"]
    assert config.get("encoder", "small") == "small" and config["epochs"] == 1 and config["val_split"] == "recording"
    state = torch.load(out / "checkpoint.pt", map_location="cpu", weights_only=False)
    assert state["finished"] and state["model"]
    assert (work / "corpus" / "samples.jsonl").is_file()      # the corpus stays where it was made


def test_a_checkpoint_over_the_limit_is_refused_and_nothing_is_written(tmp_path):
    out = tmp_path / "back"
    res = run(out, tmp_path / "work", MAX_MIB="0")
    assert res.returncode == 1 and "over MAX_MIB=0" in res.stderr
    assert not out.exists()
