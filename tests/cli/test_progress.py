"""The commands' progress display: rich bars on a terminal, plain lines in a log (a file or a pipe)."""

from __future__ import annotations

import io

from rich.console import Console

from armsight.cli.app import progress_display, progress_line


class _Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _fake_training(out: Console, clock: _Clock, every_s: float) -> None:
    """Two epochs of 10 steps, 2 s a step, reported as the train command's progress callback reports them."""
    with progress_display(out, every_s=every_s, get_time=clock) as bar:
        for epoch in range(2):
            task = bar.add_task(f"epoch {epoch + 1}/2", total=10)
            for step in range(1, 11):
                clock.t += 2.0
                bar.update(task, completed=step, description=f"epoch {epoch + 1}/2  loss {1 / step:.3f}")
        untotalled = bar.add_task("labelling", total=None)
        clock.t += 1.0
        bar.update(untotalled, completed=3)


def test_progress_line_reads_in_a_log():
    assert progress_line("train: epoch 3/40", 1200, 3840, 45.4) == "train: epoch 3/40: 1200/3840, 45 s"
    assert progress_line("labelling", 12, None, 3.0) == "labelling: 12, 3 s"


def test_a_non_terminal_console_gets_a_plain_line_per_task_start_interval_and_end():
    buffer, clock = io.StringIO(), _Clock()
    _fake_training(Console(file=buffer, force_terminal=False, width=40), clock, every_s=5.0)
    lines = buffer.getvalue().splitlines()
    # per epoch: its start, a line each 5 s (every third 2 s step), its end; the untotalled task's start and end
    assert lines == ["epoch 1/2: 0/10, 0 s", "epoch 1/2  loss 0.333: 3/10, 6 s", "epoch 1/2  loss 0.167: 6/10, 12 s",
                     "epoch 1/2  loss 0.111: 9/10, 18 s", "epoch 1/2  loss 0.100: 10/10, 20 s",
                     "epoch 2/2: 0/10, 0 s", "epoch 2/2  loss 0.333: 3/10, 6 s", "epoch 2/2  loss 0.167: 6/10, 12 s",
                     "epoch 2/2  loss 0.111: 9/10, 18 s", "epoch 2/2  loss 0.100: 10/10, 20 s",
                     "labelling: 0, 0 s", "labelling: 3, 1 s"]
    assert all("\x1b" not in line and "━" not in line for line in lines)       # no escape codes, no bar


def test_a_terminal_console_keeps_the_bars_and_prints_no_log_lines():
    buffer, clock = io.StringIO(), _Clock()
    _fake_training(Console(file=buffer, force_terminal=True, width=100), clock, every_s=5.0)
    text = buffer.getvalue()
    assert "━" in text and "10/10" in text
    assert "epoch 1/2: 0/10, 0 s" not in text


def test_a_rate_unit_adds_the_live_rate_to_log_lines_and_bars():
    assert progress_line("labelling", 120, 480, 4.0, 30.0, "frames") == "labelling: 120/480, 4 s, 30.0 frames/s"
    for terminal in (False, True):
        buffer, clock = io.StringIO(), _Clock()
        with progress_display(Console(file=buffer, force_terminal=terminal, width=120), every_s=2.0, get_time=clock,
                              rate_unit="frames") as bar:
            task = bar.add_task("labelling", total=120)
            for done in range(1, 121):
                clock.t += 0.25 if done <= 40 else 0.5      # 4 frames/s for 10 s, then 2 frames/s for 40 s
                bar.update(task, completed=done)
        text = buffer.getvalue()
        if terminal:
            assert "frames/s" in text and "━" in text
        else:
            lines = text.splitlines()
            assert lines[0] == "labelling: 0/120, 0 s"
            assert lines[1] == "labelling: 8/120, 2 s, 4.0 frames/s"
            assert lines[-2] == "labelling: 116/120, 48 s, 2.0 frames/s"  # live: the last 30 s, not the mean
            assert lines[-1] == "labelling: 120/120, 50 s, 2.4 frames/s"  # a finished task: its whole run
