"""``armsight export-model RUN_DIR --onnx FILE``: the network as ONNX, checked against PyTorch with onnxruntime.

Input ``image`` (B, 3, H, W) float32 RGB in 0..1 at the model's input size (B dynamic); outputs
``mask_logits`` (B, H, W), ``joints_camera_m`` (B, J, 3), ``base_camera_m`` (B, 3), ``type_logits`` (B, T).
The keypoint arch takes a second input, ``K_input`` (B, 3, 3), the intrinsics of the input image
(``keypoint_model.camera_for_input``; pinhole: undistort outside), and adds the raw outputs
``keypoints_px`` (B, K, 2), ``visibility_logits`` (B, K), ``log_gamma`` (B,) and ``relative_depth`` (B, K)
for the crop stage and the kinematic lifting (pipeline.py).
The model's config (robots, joint names, input size, arch) is stored as ONNX metadata (``armsight`` key, JSON).
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import torch

from armsight.labeler.dataset import atomic_file
from armsight.labeler.errors import InputError

from .checkpoint import load_run
from .keypoint_model import KeypointEstimator, camera_for_input

INPUT_NAME = "image"
OUTPUT_NAMES = ("mask_logits", "joints_camera_m", "base_camera_m", "type_logits")
KEYPOINT_INPUTS = (INPUT_NAME, "K_input")
KEYPOINT_OUTPUTS = OUTPUT_NAMES + ("keypoints_px", "visibility_logits", "log_gamma", "relative_depth")


class _KeypointGraph(torch.nn.Module):
    """The keypoint arch as one graph: (image, K_input) -> KEYPOINT_OUTPUTS."""

    def __init__(self, model: KeypointEstimator):
        super().__init__()
        self.model = model

    def forward(self, image: torch.Tensor, K_input: torch.Tensor):
        raw = self.model.raw(image)
        mask, joints, base, types = self.model.outputs_of(raw, K_input)
        return mask, joints, base, types, raw.keypoints_px, raw.visibility_logits, raw.log_gamma, raw.relative_depth


def _graph(model):
    """(module, input names, output names, example inputs) of either arch."""
    cfg = model.config
    x = torch.rand(2, 3, cfg.input_height, cfg.input_width, generator=torch.Generator().manual_seed(0))
    if isinstance(model, KeypointEstimator):
        from armsight.labeler.camera import preset

        K = torch.as_tensor(camera_for_input(preset("kinect_v2"), (cfg.input_width, cfg.input_height)).K,
                            dtype=torch.float32)
        # in eval mode: the exporter puts a module back in the mode it found it in, and a new module is in
        # training mode, which would leave ``model`` training (no test-time flip, another 2D readout)
        return (_KeypointGraph(model).eval(), KEYPOINT_INPUTS, KEYPOINT_OUTPUTS,
                (x, K.expand(2, 3, 3).contiguous()))
    return model, (INPUT_NAME,), OUTPUT_NAMES, (x,)


def export_onnx(model, path: Path, opset: int = 18) -> None:
    """Write ``model`` (eval mode, CPU) to ``path`` as a single ONNX file with a dynamic batch axis."""
    import onnx

    model = model.cpu().eval()
    module, inputs, outputs, example = _graph(model)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(module, example, str(path), input_names=list(inputs), output_names=list(outputs),
                          dynamic_axes={**{i: {0: "batch"} for i in inputs}, **{o: {0: "batch"} for o in outputs}},
                          opset_version=opset, dynamo=False)
    proto = onnx.load(str(path))
    entry = proto.metadata_props.add()
    entry.key = "armsight"
    entry.value = json.dumps(model.config.to_json())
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
def parity(model, path: Path, batch: int = 2, seed: int = 0) -> dict[str, float]:
    """Largest absolute difference per output between PyTorch and onnxruntime on random images."""
    module, inputs, outputs, example = _graph(model.cpu().eval())
    x = torch.rand(batch, *example[0].shape[1:], generator=torch.Generator().manual_seed(seed))
    feeds = (x,) + tuple(t[:1].expand(batch, *t.shape[1:]).contiguous() for t in example[1:])
    ref = [t.numpy() for t in module(*feeds)]
    got = onnx_session(path).run(list(outputs), {n: t.numpy() for n, t in zip(inputs, feeds)})
    return {name: float(np.max(np.abs(a - b))) for name, a, b in zip(outputs, ref, got)}


def export_run(run: str | Path, out: str | Path, overwrite: bool = True, atol: float = 1e-3) -> dict[str, float]:
    """Export a run's model to ``out`` (atomically) after checking onnxruntime reproduces its outputs."""
    out = Path(out)
    if out.suffix.lower() != ".onnx":
        raise InputError("the ONNX file name must end in .onnx", path=out)
    if out.exists() and not overwrite:
        raise InputError("output already exists (use $overwrite to replace it)", path=out)
    model, _ = load_run(run)
    with atomic_file(out, overwrite=overwrite) as tmp:
        export_onnx(model, tmp)
        diffs = parity(model, tmp)
        worst = max(diffs.values())
        if worst > atol:
            raise RuntimeError(f"onnxruntime differs from PyTorch by {worst:.2e} (> {atol:g}): {diffs}")
    return diffs
