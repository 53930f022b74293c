"""The experiment's goals take the image-only figures a user gets from ``predict`` (the kinematic fit, its
default) where a card or sweep row has them, and say which figure each goal used."""

from armsight.cli import experiment


def _fig(v: float) -> dict:
    return {"median": v, "ci95": [v - 1, v + 1]}


def _card(**figures) -> dict:
    return {"held_out": {"seen": {k: _fig(v) for k, v in figures.items()}, "unseen": {}}}


def _row(**figures) -> dict:
    return {"test": {"seen": {k: _fig(v) for k, v in figures.items()}, "unseen": {}}}


def _ours(lines: list[str], goal: str) -> str:
    return next(line for line in lines if line.startswith(f"| {goal} |")).split(" | ")[2]


def test_goals_prefer_the_kinematic_fit_then_the_network_keypoints_then_stage_1():
    card = _card(joint_error_median_cm=20.0, joint_error_median_cm_network=21.0,
                 joint_error_median_cm_kinematic_fit=18.0, base_error_median_cm=10.0,
                 pipeline_base_error_median_cm=11.0, pipeline_base_error_median_cm_kinematic_fit=9.5)
    rows = [_row(joint_error_median_cm=30.0, joint_error_median_cm_network=25.0) for _ in range(3)]
    lines = experiment.goals_lines(card, rows)
    assert _ours(lines, "UR joint median, held-out (cm)") == "18.00"
    assert _ours(lines, "base median, held-out (cm)") == "9.50"
    assert _ours(lines, "iiwa transfer joint median, held-out (cm)") == "25.00"     # no fit in these rows
    text = experiment.goals_sources(card, rows)
    assert "UR joints: kinematic fit" in text and "UR base: kinematic fit" in text
    assert "iiwa transfer joints: network keypoints" in text and "fine-tuned" not in text
    # an older card without the fit's base: the network keypoints' base, and the line says so
    older = _card(joint_error_median_cm=20.0, pipeline_base_error_median_cm=11.0)
    assert _ours(experiment.goals_lines(older, rows), "base median, held-out (cm)") == "11.00"
    assert "UR joints: stage 1; UR base: network keypoints" in experiment.goals_sources(older, rows, rows)
    assert "fine-tuned: network keypoints" in experiment.goals_sources(older, rows, rows)


def test_table_ii_shows_both_pipeline_figures_labelled_by_what_gives_them():
    card = _card(joint_error_median_cm_network=21.0, joint_error_median_cm_kinematic_fit=18.0)
    text = "\n".join(experiment.table_ii({**card, "training_seconds": 60.0, "train_images": 10}, []))
    assert "| joint median, the pipeline's kinematic fit (what predict writes; cm) | - | 18.00 [17.00, 19.00]" in text
    assert "| joint median, the pipeline's network keypoints (predict --no-fit; cm) | - | 21.00 [20.00, 22.00]" in text
