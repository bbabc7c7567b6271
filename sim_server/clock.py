"""The robot server's cycle clock: absolute deadlines at a fixed period (1 kHz by default).

Deadlines sit on the grid ``start + k * period`` (``next += period``, never ``now + period``), so a
late cycle does not shift the ones after it. ``wait()`` sleeps until ``spin_ns`` before the
deadline, then spins on the clock for the rest: ``time.sleep`` on Linux wakes up 50-100 us late,
spinning the last ~150 us hits the deadline within a few microseconds. (Virtual machines wake up
later, 200-400 us measured on a firecracker VM; a longer spin would take the CPU the controller
needs on a 2-core machine, so the spin stays fixed and such cycles count as late.)

Counters: ``late`` counts waits that found their deadline passed by more than ``late_ns``;
``missed`` counts grid deadlines skipped (the cycle ran a whole period late, or so late that less
than half a period was left before the next deadline).
"""

from __future__ import annotations

import time
from collections.abc import Callable

PERIOD_NS = 1_000_000  # box cycle [ns]
SPIN_NS = 150_000  # spin on the clock for the last part of each wait [ns]


class Clock:
    """Absolute-deadline pacing. period_ns: cycle [ns]; spin_ns: spun part of each wait [ns];
    late_ns: lateness above which a cycle counts as late [ns] (default: a quarter period);
    clock: monotonic time [ns]; sleep: sleeps [s] (both injectable for tests)."""

    def __init__(
        self,
        period_ns: int = PERIOD_NS,
        *,
        spin_ns: int = SPIN_NS,
        late_ns: int | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if period_ns <= 0 or spin_ns < 0:
            raise ValueError(f"Clock: period_ns > 0 and spin_ns >= 0, got {period_ns}, {spin_ns}")
        self.period_ns = int(period_ns)
        self.spin_ns = int(spin_ns)
        self.late_ns = self.period_ns // 4 if late_ns is None else int(late_ns)
        self.min_gap_ns = self.period_ns // 2
        self._clock = clock
        self._sleep = sleep
        self.next_ns = 0
        self.cycles = 0
        self.late = 0
        self.missed = 0
        self.max_lateness_ns = 0
        self.start()

    def now(self) -> int:
        """Current time on this clock [ns]."""
        return self._clock()

    def start(self, start_ns: int | None = None) -> None:
        """Restart the grid at ``start_ns`` (default now); the first deadline is one period later.
        Counters are cleared."""
        start = self._clock() if start_ns is None else int(start_ns)
        self.next_ns = start + self.period_ns
        self.cycles = self.late = self.missed = self.max_lateness_ns = 0

    def wait(self) -> int:
        """Wait for the next deadline, advance it by one period; return the lateness [ns] (>= 0).

        A deadline passed by one period or more also skips the grid deadlines that passed with it
        (counted in ``missed``), so the next deadline is the first one on the grid at least half
        a period in the future: a late cycle still leaves the controller half a period to answer.
        """
        deadline = self.next_ns
        now = self._clock()
        if now < deadline:
            bulk = deadline - now - self.spin_ns
            if bulk > 0:
                self._sleep(bulk * 1e-9)
            now = self._clock()
            while now < deadline:
                now = self._clock()
        lateness = now - deadline
        self.cycles += 1
        if lateness > self.late_ns:
            self.late += 1
        self.max_lateness_ns = max(self.max_lateness_ns, lateness)
        skipped = lateness // self.period_ns
        nxt = deadline + (skipped + 1) * self.period_ns
        if nxt - now < self.min_gap_ns:  # too little of the cycle left: skip to the next one
            nxt += self.period_ns
            skipped += 1
        self.missed += skipped
        self.next_ns = nxt
        return lateness

