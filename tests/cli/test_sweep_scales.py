"""The transfer sweep's scales: each one's training corpus holds its largest sample count, and the CLI
offers every scale."""

import pytest
from typer.testing import CliRunner

from armsight.cli.experiment_cmd import SweepScale
from armsight.cli.main import app
from armsight.estimator.workflows.experiment import SWEEP_SCALES, sweep_epochs


@pytest.mark.parametrize("name", sorted(SWEEP_SCALES))
def test_each_scale_has_the_samples_it_counts(name):
    sweep = SWEEP_SCALES[name]
    assert sweep.train.placements * sweep.train.frames >= max(sweep.counts)
    for n in sweep.counts:
        assert sweep.min_epochs <= sweep_epochs(sweep, int(0.8 * n)) <= sweep.max_epochs


def test_medium_covers_the_papers_range_at_equal_compute():
    sweep = SWEEP_SCALES["medium"]
    assert min(sweep.counts) == 25 and max(sweep.counts) == 1800 and len(sweep.seeds) >= 3
    shown = [sweep_epochs(sweep, int(0.8 * n)) * int(0.8 * n) for n in sweep.counts if n >= 100]
    assert max(shown) / min(shown) < 1.3   # every count from 100 up gets about the same samples shown


def test_cli_offers_every_sweep_scale():
    assert {s.value for s in SweepScale} == set(SWEEP_SCALES)
    result = CliRunner().invoke(app, ["experiment", "transfer", "--scale", "huge", "--root", "/nonexistent"])
    assert result.exit_code != 0
