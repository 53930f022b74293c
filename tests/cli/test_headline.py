"""The card's headline figures: medians over recordings beside the training-mean baseline's, except the
type's baseline, which is one class for a whole recording (0/1 per recording) and so its mean."""

from armsight.estimator.workflows.shipped_model import headline


def _metrics(model_type: list[float], baseline_type: list[float]) -> dict:
    return {"across_recordings": {"model": {"type_accuracy": {"median": 0.9, "ci95": [0.8, 1.0]},
                                            "joint_error_median_cm": {"median": 20.0, "ci95": [15.0, 25.0]}},
                                  "baseline": {"type_accuracy": {"median": 0.0, "ci95": [0.0, 0.5]},
                                               "joint_error_median_cm": {"median": 58.0, "ci95": [50.0, 60.0]}}},
            "per_recording": [{"model": {"type_accuracy": m}, "baseline": {"type_accuracy": b}}
                              for m, b in zip(model_type, baseline_type)]}


def test_the_type_baseline_is_the_mean_over_recordings_not_a_degenerate_median():
    h = headline(_metrics([0.9, 1.0, 0.8], [0.0, 1.0, 0.0]))
    assert abs(h["type_accuracy"]["baseline"] - 1 / 3) < 1e-9
    assert h["type_accuracy"]["baseline_statistic"] == "mean over recordings"
    assert h["type_accuracy"]["median"] == 0.9
    assert h["joint_error_median_cm_stage1"]["baseline"] == 58.0      # other figures keep the median
    assert h["recordings"] == 3


def test_without_per_recording_baselines_the_median_stays():
    h = headline({**_metrics([], []), "per_recording": []})
    assert h["type_accuracy"]["baseline"] == 0.0 and "baseline_statistic" not in h["type_accuracy"]


def _pipeline_block(joint_cm: float, base_cm: float) -> dict:
    figure = lambda v: {"median": v, "ci95": [v - 1, v + 1]}      # noqa: E731
    return {"across_recordings": {"model": {"joint_error_median_cm": figure(joint_cm),
                                            "base_error_median_cm": figure(base_cm)}}}


def test_the_card_keeps_the_kinematic_fit_that_predict_writes_beside_the_network_keypoints():
    h = headline({**_metrics([0.9], [0.0]), "pipeline": {"network": _pipeline_block(21.0, 11.5),
                                                         "kinematic_fit": _pipeline_block(18.3, 9.0)}})
    assert h["joint_error_median_cm_network"]["median"] == 21.0
    assert h["joint_error_median_cm_kinematic_fit"]["median"] == 18.3
    assert h["pipeline_base_error_median_cm"]["median"] == 11.5                  # the network keypoints' base
    assert h["pipeline_base_error_median_cm_kinematic_fit"] == {"median": 9.0, "ci95": [8.0, 10.0]}
    assert "pipeline_base_error_median_cm_kinematic_fit" not in headline(_metrics([0.9], [0.0]))


def test_the_plain_joint_and_base_figures_are_what_predict_writes_and_stage_1_says_so():
    """``joint_error_median_cm`` / ``base_error_median_cm`` on a card: the kinematic fit's, with the training-mean
    baseline beside; stage 1's own figures are ``*_stage1``."""
    h = headline({**_metrics([0.9], [0.0]), "pipeline": {"network": _pipeline_block(21.0, 11.5),
                                                         "kinematic_fit": _pipeline_block(18.3, 9.0)}})
    assert h["joint_error_median_cm"] == {"median": 18.3, "ci95": [17.3, 19.3], "baseline": 58.0}
    assert h["joint_error_median_cm_stage1"]["median"] == 20.0
    assert h["base_error_median_cm"]["median"] == 9.0
    stage1_only = headline(_metrics([0.9], [0.0]))        # no pipeline: no plain figure rather than stage 1's
    assert "joint_error_median_cm" not in stage1_only and stage1_only["joint_error_median_cm_stage1"]["median"] == 20.0
