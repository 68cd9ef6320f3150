"""Progress bars written into a file (a bench step's log, nohup) are a line every 30 s, not ten a second."""

from __future__ import annotations

import time

from vptwin_rt.progress import progress_bar


def test_a_bar_into_a_file_writes_its_first_and_last_line_only_within_the_interval(capsys):
    for _ in progress_bar(range(40), desc="steps"):
        time.sleep(0.02)  # 0.8 s: eight redraws at a terminal's 0.1 s
    written = capsys.readouterr().err
    assert written.count("steps:") <= 3, written  # the start, the end and at most one more
    assert "40/40" in written


def test_a_postfix_set_on_every_step_does_not_write_a_line_each(capsys):
    # record and training set a postfix per episode / every ten steps: tqdm's default redraws each time
    bar = progress_bar(total=40, desc="record")
    for i in range(40):
        bar.update(1)
        bar.set_postfix(kept=i + 1)
    bar.close()
    written = capsys.readouterr().err
    assert written.count("record:") <= 3, written
    assert "kept=40" in written  # the last postfix still reaches the closing line
