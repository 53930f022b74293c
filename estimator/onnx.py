"""``armsight export-model RUN_DIR --onnx FILE``: the network as ONNX, checked against PyTorch with onnxruntime.

Input ``image`` (B, 3, H, W) float32 RGB in 0..1 at the model's input size (B dynamic); outputs
``mask_logits`` (B, H, W), ``joints_camera_m`` (B, J, 3), ``base_camera_m`` (B, 3), ``type_logits`` (B, T).
The model's robots, joint names and input size are stored as ONNX metadata (``armsight`` key, JSON).
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import torch

from labeler.dataset import atomic_file
from labeler.errors import InputError

from .checkpoint import load_run
from .model import MultiObjectiveNet

INPUT_NAME = "image"
OUTPUT_NAMES = ("mask_logits", "joints_camera_m", "base_camera_m", "type_logits")


def export_onnx(model: MultiObjectiveNet, path: Path, opset: int = 18) -> None:
    """Write ``model`` (eval mode, CPU) to ``path`` as a single ONNX file with a dynamic batch axis."""
    import onnx

    model = model.cpu().eval()
    cfg = model.config
    x = torch.rand(2, 3, cfg.input_height, cfg.input_width)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(model, (x,), str(path), input_names=[INPUT_NAME], output_names=list(OUTPUT_NAMES),
                          dynamic_axes={INPUT_NAME: {0: "batch"}, **{o: {0: "batch"} for o in OUTPUT_NAMES}},
                          opset_version=opset, dynamo=False)
    proto = onnx.load(str(path))
    entry = proto.metadata_props.add()
    entry.key = "armsight"
    entry.value = json.dumps(cfg.to_json())
    onnx.checker.check_model(proto)
    onnx.save(proto, str(path))


def onnx_session(path: Path, threads: int = 0):
    """A CPU onnxruntime session (``threads`` 0: onnxruntime's default, one per core)."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.log_severity_level = 3
    options.intra_op_num_threads = threads
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


@torch.no_grad()
def parity(model: MultiObjectiveNet, path: Path, batch: int = 2, seed: int = 0) -> dict[str, float]:
    """Largest absolute difference per output between PyTorch and onnxruntime on random images."""
    cfg = model.config
    x = torch.rand(batch, 3, cfg.input_height, cfg.input_width, generator=torch.Generator().manual_seed(seed))
    ref = [t.numpy() for t in model.cpu().eval()(x)]
    got = onnx_session(path).run(list(OUTPUT_NAMES), {INPUT_NAME: x.numpy()})
    return {name: float(np.max(np.abs(a - b))) for name, a, b in zip(OUTPUT_NAMES, ref, got)}


def export_run(run: str | Path, out: str | Path, overwrite: bool = True, atol: float = 1e-3) -> dict[str, float]:
    """Export a run's model to ``out`` (atomically) after checking onnxruntime reproduces its outputs."""
    out = Path(out)
    if out.suffix.lower() != ".onnx":
        raise InputError("the ONNX file name must end in .onnx", path=out)
    if out.exists() and not overwrite:
        raise InputError("output already exists (use --overwrite to replace it)", path=out)
    model, _ = load_run(run)
    with atomic_file(out, overwrite=overwrite) as tmp:
        export_onnx(model, tmp)
        diffs = parity(model, tmp)
        worst = max(diffs.values())
        if worst > atol:
            raise RuntimeError(f"onnxruntime differs from PyTorch by {worst:.2e} (> {atol:g}): {diffs}")
    return diffs
