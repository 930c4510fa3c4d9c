"""Progress of work made of units whose costs differ by kind, with an honest estimate of the time
left: each kind's units are timed as they finish, and the work left is costed at the mean
measured time of its kind.

The fraction reported is `elapsed / (elapsed + estimated time left)`, so a display that computes
the time left as `elapsed (1 - f) / f` (the command line's, `ocrirl_cli.common.time_left`) shows
exactly the estimate. Before a kind has been timed, its units are costed at the mean of the kinds
timed so far (FQI: a tree growth and a leaf refit differ by ten times; the first refit comes
right after the first growth).
"""

from __future__ import annotations

import time
from collections.abc import Callable


class PacedWork:
    """`counts` kind -> number of units; `finished(kind)` records one unit of that kind as done
    (its time: since the previous call, or since construction) and returns the fraction done.
    `clock` is time.perf_counter unless a test gives another."""

    def __init__(self, counts: dict[str, int], clock: Callable[[], float] = time.perf_counter) -> None:
        self.left = {kind: int(n) for kind, n in counts.items()}
        self.spent = {kind: 0.0 for kind in counts}
        self.done = {kind: 0 for kind in counts}
        self.clock = clock
        self.start = self.last = clock()

    def finished(self, kind: str) -> float:
        """Record a unit of `kind` as done now; the fraction of the work done, by time."""
        now = self.clock()
        self.spent[kind] += now - self.last
        self.done[kind] += 1
        self.left[kind] -= 1
        self.last = now
        return self.fraction()

    def time_left(self) -> float:
        """Seconds the remaining units should take at the mean measured time of their kind (of all
        timed units for a kind not timed yet)."""
        timed = [k for k in self.done if self.done[k]]
        if not timed:
            return float("inf")
        overall = sum(self.spent[k] for k in timed) / sum(self.done[k] for k in timed)
        mean = {k: self.spent[k] / self.done[k] if self.done[k] else overall for k in self.left}
        return sum(n * mean[k] for k, n in self.left.items() if n > 0)

    def fraction(self) -> float:
        """elapsed / (elapsed + time left): 1 when nothing is left, 0 before any unit is timed."""
        if not any(n > 0 for n in self.left.values()):
            return 1.0
        left = self.time_left()
        elapsed = self.last - self.start
        return 0.0 if left == float("inf") or elapsed + left <= 0 else elapsed / (elapsed + left)
