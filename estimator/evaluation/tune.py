"""The settings a keypoint model chooses on its validation data and keeps in its checkpoint, in the order
each needs the previous one: the inference settings (test-time flip, stage mix, the fit's depth weight:
tune_inference.py; the flip changes the masks), the mask threshold (mask_threshold.py; the silhouette
alignment works on thresholded masks), the silhouette gate (silhouette_gate.py). ``tune_run`` makes the
three choices one after the other, each written into the checkpoint before the next is chosen;
``armsight tune`` runs it and ``armsight train`` at its end. The single steps stay callable (the tuners'
own ``choose_*``/``write_*``, and ``armsight tune-inference`` / ``mask-threshold`` / ``silhouette-gate``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from armsight.labeler.errors import InputError


@dataclass(frozen=True)
class Tuner:
    """One choose-on-validation-and-write step."""

    name: str                       # the step's name (its command without "armsight ")
    what: str                       # what it chooses, for messages
    choose: Callable                # choose(checkpoint, dataset, recordings, progress=) -> choice
    write: Callable                 # write(checkpoint, choice) -> path written


def tuners() -> tuple[Tuner, ...]:
    """The steps, in the order each needs the previous one's setting."""
    from . import mask_threshold as mt
    from . import silhouette_gate as sg
    from . import tune_inference as ic

    return (Tuner("tune-inference", "test-time flip, stage mix and fit depth weight", ic.choose_inference,
                  ic.write_inference_choice),
            Tuner("mask-threshold", "mask threshold", mt.choose_mask_threshold, mt.write_mask_threshold),
            Tuner("silhouette-gate", "silhouette gate", sg.choose_silhouette_gate, sg.write_gate))


STEPS = ("tune-inference", "mask-threshold", "silhouette-gate")


@dataclass
class TuneResult:
    """Each step's choice (by step name) and the steps skipped with the reason (e.g. no validation data)."""

    choices: dict[str, object] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)


def tune_run(checkpoint: str | Path, dataset: str | Path, recordings: int = 30, steps: tuple[str, ...] = STEPS,
             write: bool = True, progress=None, log=None) -> TuneResult:
    """Choose (and with ``write`` keep in ``checkpoint``) each of ``steps`` on the run's validation data in
    ``dataset``, in ``STEPS`` order. A step the data cannot serve (InputError: no validation recording, ...)
    is skipped with its reason and the checkpoint keeps that setting; ``progress(step, done, total)``."""
    unknown = set(steps) - set(STEPS)
    if unknown:
        raise InputError(f"unknown tuning steps {sorted(unknown)}; they are {', '.join(STEPS)}")
    if not write and len(steps) > 1:
        # each step is chosen on the previous one's written setting: without writing they would not chain
        raise InputError("without writing, tune one step at a time (the later steps need the earlier ones' "
                         "settings in the checkpoint)")
    result = TuneResult()
    for tuner in (t for t in tuners() if t.name in steps):
        step_progress = None if progress is None else (lambda d, t, n=tuner.name: progress(n, d, t))
        try:
            choice = tuner.choose(Path(checkpoint), Path(dataset), recordings, progress=step_progress)
        except InputError as exc:
            result.skipped[tuner.name] = str(exc)
            if log:
                log(f"{tuner.name}: skipped ({exc}); the checkpoint keeps its {tuner.what}")
            continue
        if write:
            tuner.write(Path(checkpoint), choice)
        result.choices[tuner.name] = choice
        if log:
            log(f"{tuner.name}: {tuner.what} chosen" + (" and written into the checkpoint" if write else ""))
    return result
