"""What a long job prints while it works: a tqdm bar on a terminal, else a line every 5 %.

The leaderboard counts episodes, ``robosync tune`` trials and ``robosync reference`` steps through
the one :class:`Progress`, so a job piped into a file or a CI log is never silent for minutes. The
time left is estimated from the work done since the first update, less the kernels' compile time in
this process: a first run's compiling (``envs.robosync.kernel_cache``) is not taken for the pace.
"""

from __future__ import annotations

import sys
import time

from tqdm import tqdm

from envs.robosync.kernel_cache import compile_seconds

PROGRESS_STEP = 0.05
"""fraction of the total between two progress lines when the output is not a terminal"""


class Progress:
    """``unit`` done of ``total``: a tqdm bar on a terminal, else a line on stdout every
    ``PROGRESS_STEP`` of the total (``enabled``: None chooses by whether stdout is a terminal,
    False prints nothing). ``initial``: already done before this run (not timed)."""

    def __init__(self, total: int, enabled: bool | None, unit: str = "episodes", initial: int = 0):
        self.total, self.unit, self.start = total, unit, time.monotonic()
        self.done = self.initial = min(initial, total)
        self.clock = None
        """(time, done, compile seconds) at the first update: where the pace is measured from"""
        tty = sys.stdout.isatty()
        on_bar = enabled or (enabled is None and tty)
        self.bar = tqdm(total=total, initial=self.done, desc=unit, unit=unit) if on_bar else None
        self.lines = enabled is None and not tty and total > 0
        self.next_line = PROGRESS_STEP
        while self.lines and self.next_line <= self.done / total + 1e-12:
            self.next_line += PROGRESS_STEP

    def update(self, n: int = 1, note: str = "") -> None:
        """``n`` more done; ``note`` (e.g. the best value so far) ends the line."""
        self.set(self.done + n, note)

    def set(self, done: int, note: str = "") -> None:
        """``done`` of the total are done (a count that another process may have advanced)."""
        done = min(done, self.total)
        now = time.monotonic()
        if self.clock is None:
            self.clock = (now, done, compile_seconds())
        if self.bar is not None:
            self.bar.update(done - self.done)
            if note:
                self.bar.set_postfix_str(note)
        self.done = done
        if self.bar is None and self.lines and done / self.total >= self.next_line - 1e-12:
            left = self.seconds_left(now, done)
            left = "" if left is None else f", about {left:.0f} s left"
            print(f"{self.unit} {done}/{self.total} ({100 * done / self.total:.0f}%), {now - self.start:.0f} s{left}"
                  f"{'; ' + note if note else ''}", flush=True)  # fmt: skip
            while self.next_line <= done / self.total + 1e-12:
                self.next_line += PROGRESS_STEP

    def seconds_left(self, now: float, done: int) -> float | None:
        """The time the rest will take at the pace since the first update, compiling left out; None
        before there is a pace (at the first update) and when all is done."""
        t0, done0, compiled0 = self.clock
        if done <= done0 or done >= self.total:
            return None
        working = max(now - t0 - (compile_seconds() - compiled0), 0.0)
        return working / (done - done0) * (self.total - done)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
