"""Choosing a model's silhouette gate (estimator/evaluation/silhouette_gate.py) and keeping it in the checkpoint."""

from __future__ import annotations

import shutil

import pytest

from armsight.estimator.evaluation.silhouette_gate import GateChoice, choose_gate, gate_table, write_gate
from armsight.estimator.evaluation.tuning import validation_indices
from armsight.estimator.inference.silhouette import MIN_IOU, model_gate, validation_error_at, validation_note
from armsight.estimator.networks.checkpoint import load_checkpoint, load_run
from armsight.estimator.workflows.shipped_model import BASE_MODEL
from armsight.labeler.errors import InputError


def _row(start, found, before, after):
    return {"recording": "r", "start_cm": start, "found_cm": found, "iou_before": before, "iou_found": after}


def test_a_gate_keeps_the_refinements_that_reach_it():
    rows = [_row(20.0, 5.0, 0.30, 0.45),    # poor masks, and yet the refinement helps a lot
            _row(10.0, 3.0, 0.40, 0.62),
            _row(4.0, 30.0, 0.50, 0.55),    # the refinement ran off: its IoU stayed low
            _row(6.0, 2.0, 0.60, 0.80),
            _row(8.0, 9.0, 0.70, 0.60)]     # the IoU fell: never kept, whatever the gate
    gates = (0.0, 0.5, 0.6, 0.62, 0.7)
    table = {t["gate"]: t for t in gate_table(rows, gates)}
    assert [table[g]["kept"] for g in gates] == [4, 3, 2, 2, 1]
    assert [table[g]["median_cm"] for g in gates] == [5.0, 8.0, 4.0, 4.0, 8.0]
    assert table[0.0]["max_cm"] == 30.0 and table[0.6]["max_cm"] == 20.0
    # 0.6 and 0.62 tie on median, p75 and worst case (no refinement ended between them): the lower is kept
    assert choose_gate(list(table.values())) == 0.6
    # where median and p75 tie, the lower worst case wins before strictness
    tied = [{"gate": 0.0, "median_cm": 5.7, "p75_cm": 8.2, "max_cm": 37.7},
            {"gate": 0.3, "median_cm": 5.7, "p75_cm": 8.2, "max_cm": 55.0}]
    assert choose_gate(tied) == 0.0
    with pytest.raises(ValueError):
        gate_table([])


def test_the_gate_is_written_into_the_checkpoint_and_read_back(tmp_path):
    model, meta = load_run(BASE_MODEL)
    assert model_gate(model) == meta["silhouette_gate"]["chosen"]      # the shipped model's own
    assert model_gate(type("Old", (), {"config": object()})()) == MIN_IOU  # a checkpoint from before gates
    tuned = tmp_path / "tuned.pt"
    shutil.copy(BASE_MODEL, tuned)
    choice = GateChoice(0.3, [{"gate": 0.3, "kept": 2, "median_cm": 1.0, "p75_cm": 2.0, "max_cm": 3.0}], [], "ds")
    write_gate(tuned, choice)
    model, meta = load_run(tuned)
    assert model_gate(model) == 0.3 and meta["silhouette_gate"]["chosen"] == 0.3
    assert meta["silhouette_gate"]["table"] == choice.table
    before, after = load_checkpoint(BASE_MODEL), load_checkpoint(tuned)
    assert all((before["model"][k] == after["model"][k]).all() for k in before["model"])   # weights untouched
    assert list(tmp_path.iterdir()) == [tuned]                                             # nothing half-written


def test_validation_recordings_say_how_far_an_overlap_as_good_was_off():
    record = {"chosen": 0.5, "recordings": [_row(20.0, 5.0, 0.30, 0.45),   # not kept: returned at 0.30, 20 cm
                                            _row(10.0, 3.0, 0.40, 0.62),   # kept: 0.62, 3 cm
                                            _row(6.0, 2.0, 0.60, 0.80),    # kept: 0.80, 2 cm
                                            _row(8.0, 9.0, 0.70, 0.60)]}   # IoU fell: returned at 0.70, 8 cm
    v = validation_error_at(record, 0.65)            # those that overlapped no better: 0.30 and 0.62
    assert v == {"recordings": 2, "of": 4, "iou": 0.65, "lowest_iou": 0.30, "median_cm": 11.5, "max_cm": 20.0}
    assert validation_error_at(record, 0.9)["max_cm"] == 20.0 and validation_error_at(record, 0.9)["recordings"] == 4
    assert validation_error_at(record, 0.75)["median_cm"] == 8.0
    assert validation_error_at(record, 0.25) == {"recordings": 0, "of": 4, "iou": 0.25, "lowest_iou": 0.30}
    assert validation_error_at(None, 0.5) is None and validation_error_at({"chosen": 0.5}, 0.5) is None
    assert "20.0 cm off at worst (11.5 median)" in validation_note(v) and "the 2 of the model's 4" in validation_note(v)
    assert "do not trust" in validation_note(validation_error_at(record, 0.25)) and validation_note(None) is None


def test_validation_recordings_must_be_listed_and_present(tmp_path):
    class Item:
        def __init__(self, session):
            self.session = session

    data = type("D", (), {"items": [Item("a"), Item("b"), Item("c")]})()
    assert validation_indices({"val_sessions": ["c", "a"]}, data, 30, tmp_path) == [0, 2]
    assert validation_indices({"val_sessions": ["c", "a"]}, data, 1, tmp_path) == [0]
    for meta, words in (({}, "no validation recordings"), ({"val_sessions": ["x"]}, "the dataset it trained on")):
        with pytest.raises(InputError, match=words):
            validation_indices(meta, data, 30, tmp_path)
