"""progress_bar: a live bar on a terminal, a few plain lines in a log file."""

from __future__ import annotations

import io
import re

import raytold_jax.progress as progress
from raytold_jax.progress import PLAIN_LINES, PLAIN_SECONDS, progress_bar


class TerminalStream(io.StringIO):
    def isatty(self) -> bool:
        return True


def lines_of(text: str) -> list[str]:
    assert text.endswith("\n")
    return text[:-1].split("\n")


def test_log_file_gets_few_plain_lines_and_no_carriage_returns():
    log = io.StringIO()
    # mininterval=0: tqdm redraws on every update, so only progress_bar thins the lines out.
    with progress_bar(100, desc="eval", unit="ep", file=log, mininterval=0) as bar:
        for _ in range(100):
            bar.update(1)
    text = log.getvalue()
    assert "\r" not in text
    lines = lines_of(text)
    # The first line, one every 5 units, and none twice: 0, 5, ..., 100.
    assert len(lines) == PLAIN_LINES + 1
    assert all(line.startswith("eval:") for line in lines)
    assert [re.search(r" (\d+)/100 ", line).group(1) for line in lines] == [
        str(n) for n in range(0, 101, 5)
    ]


def test_forced_refreshes_are_thinned_out_too():
    """The evaluation runner sets ``bar.n`` and refreshes after every chunk; leave=False."""
    log = io.StringIO()
    bar = progress_bar(1000, desc="paper", unit="ep", file=log, leave=False)
    for done in range(0, 1001, 3):
        bar.n = done
        bar.set_postfix(step=done, success=done // 2)  # refreshes
        bar.refresh()
    bar.n = 1000
    bar.close()
    text = log.getvalue()
    assert "\r" not in text
    lines = lines_of(text)
    assert 2 <= len(lines) <= PLAIN_LINES + 2
    assert "1000/1000" in lines[-1]
    assert text.isascii()


def test_resumed_bar_and_a_run_stopped_early_end_with_their_last_count():
    log = io.StringIO()
    with progress_bar(200, unit="step", file=log, initial=150) as bar:
        bar.update(7)
    lines = lines_of(log.getvalue())
    assert "150/200" in lines[0]
    assert "157/200" in lines[-1]
    assert len(lines) == 2


def test_terminal_keeps_the_live_bar():
    screen = TerminalStream()
    with progress_bar(100, desc="train", file=screen, mininterval=0) as bar:
        for _ in range(100):
            bar.update(1)
    assert screen.getvalue().count("\r") > PLAIN_LINES + 1


def test_disabled_bar_writes_nothing():
    log = io.StringIO()
    with progress_bar(100, file=log, disable=True) as bar:
        bar.update(100)
    assert log.getvalue() == ""


def test_a_bar_that_does_not_move_still_writes_a_line_a_minute(monkeypatch):
    """A large evaluation refreshes after every chunk for many minutes before its first
    episode ends; the log gets a line (with the postfix's step) every PLAIN_SECONDS."""
    now = [0.0]
    monkeypatch.setattr(progress.time, "monotonic", lambda: now[0])
    log = io.StringIO()
    bar = progress_bar(1000, desc="large", unit="ep", file=log, leave=False)
    for step in range(10, 310, 10):  # a chunk every 20 s, no episode finished
        now[0] += 20.0
        bar.set_postfix(step=step)
    lines = lines_of(log.getvalue())
    assert len(lines) == 1 + int(30 * 20.0 // PLAIN_SECONDS)  # the first, then one a minute
    assert "step=30" in lines[1] and all(" 0/1000 " in line for line in lines)
    bar.close()
