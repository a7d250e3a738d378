"""Progress bars that read well both on a terminal and in a log file.

On a terminal, tqdm redraws one line in place with carriage returns. Written to a log file or a
CI console, every redraw becomes a frame of its own, and a long run floods the log. ``progress_bar``
keeps tqdm's live bar where the stream is a TTY and, anywhere else, prints a plain ASCII line every
``1 / PLAIN_LINES`` of the total, at least every ``PLAIN_SECONDS`` while the bar is refreshed
(a 1 000-scenario evaluation can run half an hour before its first episode ends), and once at
the end, with no carriage returns.
"""

from __future__ import annotations

import sys
import time
from typing import IO, Any

from tqdm import tqdm

# Lines a bar writes off a terminal over its whole total (one every 5%), besides the first one.
PLAIN_LINES = 20
# ... and at least one line per this many seconds of a bar that is refreshed without moving on.
PLAIN_SECONDS = 60.0


class PlainLineBar(tqdm):
    """A tqdm bar that writes whole lines (``"...\\n"``, never ``"\\r"``) and at most one per
    ``total / PLAIN_LINES`` units of progress, or per ``PLAIN_SECONDS`` of refreshes that do not
    move it, plus the first and the last.

    Every way tqdm redraws (``update``, ``refresh``, ``set_postfix``, ``close``) goes through
    ``display``, which is where the lines are thinned out.
    """

    _printed_n: float | None = None  # progress (in units) at the last line written
    _printed_at: float = 0.0  # time.monotonic() of the last line written

    @property
    def _units_per_line(self) -> float:
        return max(1, int(self.total) // PLAIN_LINES) if self.total else 1

    def display(self, msg: str | None = None, pos: int | None = None) -> bool:
        """Write the bar as one line if it has moved on by ``_units_per_line`` since the last
        line, reached its total, or last wrote ``PLAIN_SECONDS`` ago. ``msg`` (tqdm's way of
        clearing a bar) writes nothing."""
        if msg is not None:
            return False  # returning False also stops close() writing its clearing "\r"
        finished = bool(self.total) and self.n >= self.total
        due = (
            self._printed_n is None
            or self.n - self._printed_n >= self._units_per_line
            or (finished and self.n != self._printed_n)
            or time.monotonic() - self._printed_at >= PLAIN_SECONDS
        )
        if due:
            self._write_line()
        return True

    def close(self) -> None:
        """Write the last line if progress moved since the one before; no blank or "\\r"."""
        if not self.disable and self.n != self._printed_n:
            self._write_line()
        self.leave = False  # tqdm's leave=True path would add an empty line
        super().close()

    def _write_line(self) -> None:
        self.fp.write(f"{self}\n")
        self.fp.flush()
        self._printed_n = self.n
        self._printed_at = time.monotonic()


def progress_bar(
    total: int | None,
    desc: str | None = None,
    unit: str = "it",
    disable: bool = False,
    file: IO[str] | None = None,
    **tqdm_kwargs: Any,
) -> tqdm:
    """A tqdm bar over ``total`` units: live on a TTY, a plain line every 5% anywhere else.

    ``file`` defaults to ``sys.stderr`` (looked up at call time, as tqdm does); the remaining
    keyword arguments go to tqdm unchanged (``initial``, ``leave``, ...). Off a TTY the bar is
    drawn in ASCII. Jupyter streams are not TTYs, so notebooks get the plain lines too.
    """
    stream = sys.stderr if file is None else file
    on_terminal = bool(getattr(stream, "isatty", lambda: False)())
    if on_terminal:
        return tqdm(total=total, desc=desc, unit=unit, disable=disable, file=stream, **tqdm_kwargs)
    tqdm_kwargs.setdefault("ascii", True)
    return PlainLineBar(
        total=total, desc=desc, unit=unit, disable=disable, file=stream, **tqdm_kwargs
    )
