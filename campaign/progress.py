"""Progress of a campaign on the terminal: rows done / total, rate, ETA.

On a terminal the line is redrawn in place (at least once a second); otherwise (a log, a
pipe) one line is printed at most every `every_s` seconds and at the end, and every
`every_s` (> 0) seconds while no row finishes (then followed by the time since the last
row, or since the start), each of the form

    campaign: 12/48 rows (3 errors), 1.9 microgrids/min, elapsed 6:20, ETA 0:19:00

Rates count rows of this run only (rows skipped as already done are not work), and
microgrids/min = rows/min divided by the number of modes.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO


def _clock(seconds: float) -> str:
    if seconds != seconds or seconds == float("inf"):
        return "?"
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


class Progress:
    """Counts finished rows of a run of `total` rows and reports them on `stream`."""

    def __init__(self, total: int, modes: int, stream: TextIO | None = None, every_s: float = 2.0):
        self.total = total
        self.modes = max(1, modes)
        self.stream = stream or sys.stderr
        self.every_s = every_s
        self.done = 0
        self.errors = 0
        self.started = time.monotonic()
        self._last = 0.0
        self._last_row = self.started
        self._shown_done = -1
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def line(self) -> str:
        elapsed = time.monotonic() - self.started
        rate = self.done / elapsed * 60.0 if elapsed > 0 else 0.0
        eta = (self.total - self.done) / (rate / 60.0) if rate > 0 else float("inf")
        errors = f" ({self.errors} errors)" if self.errors else ""
        return (f"campaign: {self.done}/{self.total} rows{errors}, {rate / self.modes:.2f} microgrids/min, "
                f"elapsed {_clock(elapsed)}, ETA {_clock(eta) if self.done < self.total else '0:00:00'}")

    def update(self, error: bool = False) -> None:
        """One more row done (an error row if `error`)."""
        self.done += 1
        self.errors += int(error)
        self._last_row = time.monotonic()
        self.show()

    def show(self, force: bool = False) -> None:
        now = time.monotonic()
        if self._tty:
            self.stream.write("\r" + self.line() + "\033[K")
            self.stream.flush()
        elif force or now - self._last >= self.every_s or self.done == self.total:
            self.stream.write(self.line() + "\n")
            self.stream.flush()
            self._last = now
            self._shown_done = self.done

    def tick(self) -> None:
        """Nothing finished: off a terminal the line is repeated every `every_s` (> 0) seconds
        with the time since the last row, so a log shows the run alive; on a terminal it is
        redrawn once a second (the elapsed time)."""
        now = time.monotonic()
        if self._tty:
            if now - self._last >= 1.0:
                self._last = now
                self.show()
        elif self.every_s > 0 and now - self._last >= self.every_s:
            since = "the last row" if self.done else "the start"
            self.stream.write(f"{self.line()}; {_clock(now - self._last_row)} since {since}\n")
            self.stream.flush()
            self._last = now

    def finish(self) -> None:
        if self._tty:
            self.stream.write("\n")
        elif self._shown_done != self.done:
            self.show(force=True)
