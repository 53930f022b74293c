"""The experiment's goals take the image-only figures a user gets from ``predict`` (the kinematic fit, its
default) where a card or sweep row has them, and say which figure each goal used.

Checked by structure (the table's rows found by their goal or figure key, the figures' values, the sources
in their order), not by the documents' wording."""

import re

from armsight.estimator.workflows import experiment
from armsight.estimator.workflows.orchestration import GOALS

UR_JOINTS, IIWA_JOINTS, _, _, UR_BASE, _ = (name for name, _ in GOALS)
SOURCES = dict(experiment.IMAGE_ONLY_JOINTS)          # figure key -> the name of what gives it


def _fig(v: float) -> dict:
    return {"median": v, "ci95": [v - 1, v + 1]}


def _card(**figures) -> dict:
    return {"held_out": {"seen": {k: _fig(v) for k, v in figures.items()}, "unseen": {}}}


def _row(**figures) -> dict:
    return {"test": {"seen": {k: _fig(v) for k, v in figures.items()}, "unseen": {}}}


def _table(lines: list[str]) -> dict[str, list[str]]:
    """A markdown table's body rows by their first cell (the header and separator rows dropped)."""
    rows = [[c.strip() for c in line.strip().strip("|").split("|")] for line in lines if line.startswith("|")]
    return {r[0]: r[1:] for r in rows[2:]}


def _numbers(cell: str) -> list[float]:
    return [float(v) for v in re.findall(r"-?\d+(?:\.\d+)?", cell)]


def _ours(lines: list[str], goal: str) -> float:
    """The goal's row's "ours" figure (the column after the target)."""
    return _numbers(_table(lines)[goal][1])[0]


def _sources(text: str) -> list[str]:
    """The sources goals_sources names, in its order (UR joints, UR base, iiwa joints, fine-tuned joints)."""
    names = "|".join(re.escape(n) for n in (*SOURCES.values(), "-"))
    return re.findall(rf": ({names})(?=[;.])", text)


def test_goals_prefer_the_kinematic_fit_then_the_network_keypoints_then_stage_1():
    card = _card(joint_error_median_cm_stage1=20.0, joint_error_median_cm_network=21.0,
                 joint_error_median_cm_kinematic_fit=18.0, base_error_median_cm_stage1=10.0,
                 pipeline_base_error_median_cm=11.0, pipeline_base_error_median_cm_kinematic_fit=9.5)
    rows = [_row(joint_error_median_cm_stage1=30.0, joint_error_median_cm_network=25.0) for _ in range(3)]
    lines = experiment.goals_lines(card, rows)
    assert set(_table(lines)) >= {name for name, _ in GOALS}        # a row per goal
    assert _ours(lines, UR_JOINTS) == 18.0
    assert _ours(lines, UR_BASE) == 9.5
    assert _ours(lines, IIWA_JOINTS) == 25.0                         # no fit in these rows
    fit, network, stage_1 = (SOURCES[k] for k in ("joint_error_median_cm_kinematic_fit",
                                                   "joint_error_median_cm_network",
                                                   "joint_error_median_cm_stage1"))
    assert _sources(experiment.goals_sources(card, rows)) == [fit, fit, network]     # no fine-tuned rows given
    # an older card without the fit: stage 1's joints, the network keypoints' base, and the sources say so
    older = _card(joint_error_median_cm_stage1=20.0, pipeline_base_error_median_cm=11.0)
    assert _ours(experiment.goals_lines(older, rows), UR_BASE) == 11.0
    assert _sources(experiment.goals_sources(older, rows, rows)) == [stage_1, network, network, network]


def test_table_ii_shows_both_pipeline_figures_labelled_by_what_gives_them():
    card = _card(joint_error_median_cm_network=21.0, joint_error_median_cm_kinematic_fit=18.0)
    table = _table(experiment.table_ii({**card, "training_seconds": 60.0, "train_images": 10}, []))
    names = {key: name for key, name, _ in experiment.ROWS}
    for key, value in (("joint_error_median_cm_kinematic_fit", 18.0), ("joint_error_median_cm_network", 21.0)):
        name = names[key]
        assert SOURCES[key] in name                                  # the row names what gives the figure
        paper_full, ours_held_out = table[name][:2]
        assert paper_full == "-" and _numbers(ours_held_out) == [value, value - 1, value + 1]
    assert names["joint_error_median_cm_kinematic_fit"] != names["joint_error_median_cm_network"]
