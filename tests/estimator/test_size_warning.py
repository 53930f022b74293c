"""The warning about images of sizes a model did not train on: one line, however many sizes there are."""

from __future__ import annotations

from armsight.estimator.data.datasets import WarnOnce, warn_sizes


def test_many_untrained_sizes_give_one_short_line():
    said = []
    trained = [[300 + k, 200 + k] for k in range(150)]
    meta = {"source_sizes": trained, "input_size": [256, 212]}
    warn_once = WarnOnce(said.append)
    warn_sizes(meta, {(331, 265), (402, 301), (512, 424), (640, 480), (300, 200)}, warn_once)
    warn_sizes(meta, {(331, 265), (402, 301), (512, 424), (640, 480)}, warn_once)   # the same ones again: silent
    assert said == ["images of 4 sizes, 331x265 to 640x480, the model was trained on images of 150 sizes, 300x200 "
                    "to 449x349: resizing to 256x212 (3D outputs assume the training camera's view)"]


def test_few_sizes_are_listed_and_trained_sizes_are_not_warned_about():
    said = []
    meta = {"source_sizes": [[512, 424]], "input_size": [256, 212]}
    warn_once = WarnOnce(said.append)
    warn_sizes(meta, {(512, 424)}, warn_once)
    assert said == []
    warn_sizes(meta, {(640, 480), (512, 424)}, warn_once)
    assert said == ["images of 640x480, the model was trained on images of 512x424: resizing to 256x212 (3D outputs "
                    "assume the training camera's view)"]


def test_training_note_on_mixed_sizes_is_one_short_line():
    from types import SimpleNamespace

    from armsight.estimator.training.build import BuiltModel, size_notes
    from armsight.estimator.training.config import TrainConfig

    said = []
    sizes = {(300 + k, 200 + k) for k in range(150)}
    data = SimpleNamespace(image_sizes=sizes)
    built = BuiltModel(SimpleNamespace(config=SimpleNamespace(input_width=256, input_height=212)))
    notes = size_notes(TrainConfig(datasets=["d"], out="o"), data, built, WarnOnce(said.append))
    assert notes == []
    assert said == ["datasets have images of 150 sizes, 300x200 to 449x349; all are resized to 256x212"]
