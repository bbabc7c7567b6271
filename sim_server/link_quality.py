"""Link quality as the KUKA box rates it: sliding-window statistics of the FRI link.

Quality is derived per cycle over a sliding window of the last ``QUALITY_WINDOW`` cycles from
the answer rate, the mean round trip (latency) and its standard deviation (jitter), with period
T (``server`` records each cycle; the front-ends report the statistics):

    PERFECT       miss rate <= 1 %   and latency <= 0.5 T and jitter <= 0.25 T
    OK            miss rate <= 5 %   and latency <= 0.8 T and jitter <= 0.5 T
    BAD           miss rate <= 20 %
    UNACCEPTABLE  otherwise, or no answer in the window (also before the first cycle)

In lockstep there are no misses and timing does not count (determinism), so quality is PERFECT
once answers flow.
"""

from __future__ import annotations

import math
from collections import deque

from protocol.messages import Quality
from sim_server.clock import PERIOD_NS

QUALITY_WINDOW = 100  # cycles in the link-quality window
# Quality thresholds: (quality, max miss rate, max latency / T, max jitter / T).
QUALITY_THRESHOLDS = (
    (Quality.PERFECT, 0.01, 0.5, 0.25),
    (Quality.OK, 0.05, 0.8, 0.5),
    (Quality.BAD, 0.20, math.inf, math.inf),
)


class LinkQuality:
    """Sliding-window link statistics and quality. window: cycles; period_ns: cycle [ns];
    timing: let latency and jitter count (False in lockstep). O(1) per cycle (integer sums)."""

    def __init__(
        self, window: int = QUALITY_WINDOW, period_ns: int = PERIOD_NS, *, timing: bool = True
    ) -> None:
        if window < 1:
            raise ValueError(f"LinkQuality.window: must be >= 1, got {window}")
        self.window = window
        self.period_ns = period_ns
        self.timing = timing
        self._ring: deque[int] = deque()  # rtt [ns] per cycle, -1 for a miss
        self._answered = 0
        self._sum = 0
        self._sum2 = 0
        self.miss_counter = 0  # misses since start
        self.quality = Quality.UNACCEPTABLE

    def record(self, answered: bool, rtt_ns: int) -> Quality:
        """Add one cycle (answered in time with round trip rtt_ns [ns], or missed); return the
        quality over the window."""
        r = int(rtt_ns) if answered else -1
        self._ring.append(r)
        if r >= 0:
            self._answered += 1
            self._sum += r
            self._sum2 += r * r
        else:
            self.miss_counter += 1
        if len(self._ring) > self.window:
            old = self._ring.popleft()
            if old >= 0:
                self._answered -= 1
                self._sum -= old
                self._sum2 -= old * old
        self.quality = self._classify()
        return self.quality

    @property
    def answer_rate(self) -> float:
        """Answered share of the window's cycles (0 when empty)."""
        return self._answered / len(self._ring) if self._ring else 0.0

    @property
    def miss_rate(self) -> float:
        """Missed share of the window's cycles (1 when empty)."""
        return 1.0 - self.answer_rate if self._ring else 1.0

    @property
    def latency_s(self) -> float:
        """Mean round trip of the window's answered cycles [s] (0 when none)."""
        return self._sum / self._answered * 1e-9 if self._answered else 0.0

    @property
    def jitter_s(self) -> float:
        """Standard deviation of the window's round trips [s] (0 when fewer than two)."""
        n = self._answered
        if n < 2:
            return 0.0
        var = (self._sum2 - self._sum * self._sum / n) / n
        return math.sqrt(max(var, 0.0)) * 1e-9

    def _classify(self) -> Quality:
        if self._answered == 0:
            return Quality.UNACCEPTABLE
        miss = self.miss_rate
        t = self.period_ns * 1e-9
        lat, jit = (self.latency_s / t, self.jitter_s / t) if self.timing else (0.0, 0.0)
        for quality, max_miss, max_lat, max_jit in QUALITY_THRESHOLDS:
            if miss <= max_miss and lat <= max_lat and jit <= max_jit:
                return quality
        return Quality.UNACCEPTABLE
