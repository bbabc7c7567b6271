"""Loop timing: absolute deadlines, per-tick statistics, and the real-time policy.

Deadlines sit on a fixed grid ``start + k * period`` (``next += period``, never
``now + period``), so a late tick does not shift the ticks after it. ``wait()`` sleeps with
``time.sleep`` until ``spin_ns`` before the deadline, then spins on the clock: on Linux
``time.sleep`` wakes up typically 50-100 us late (timer slack of 50 us for normal threads plus
wake-up latency), so sleeping the bulk and spinning the last ~150 us hits the deadline within a
few microseconds, at the cost of up to ``spin_ns`` of busy CPU per tick.
"""

from __future__ import annotations

import gc as gc_module
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from daemon.errors import ConfigError

SPIN_NS = 150_000  # spin on the clock for the last part of each wait [ns]
MODES = ("enforce", "ignore")
GC_POLICIES = ("freeze", "disable", "default")


class Deadline:
    """Absolute deadlines every ``period_ns`` [ns] on the grid ``start_ns + k * period_ns``.

    clock: monotonic time [ns] (injectable for tests); sleep: sleeps [s]; spin_ns: the last part
    of each wait spent spinning on ``clock`` [ns]; start_ns: grid origin (default: now), the first
    deadline is one period after it.
    """

    def __init__(
        self,
        period_ns: int,
        *,
        clock: Callable[[], int] = time.monotonic_ns,
        sleep: Callable[[float], None] = time.sleep,
        spin_ns: int = SPIN_NS,
        start_ns: int | None = None,
    ) -> None:
        if not _is_int(period_ns) or period_ns <= 0:
            raise ConfigError("period_ns", f"must be an integer > 0 [ns], got {period_ns!r}")
        if not _is_int(spin_ns) or spin_ns < 0:
            raise ConfigError("spin_ns", f"must be an integer >= 0 [ns], got {spin_ns!r}")
        self.period_ns = int(period_ns)
        self.spin_ns = int(spin_ns)
        self._clock = clock
        self._sleep = sleep
        self.overruns = 0  # waits that found their deadline already passed
        self.missed = 0  # deadlines skipped entirely (late by one period or more)
        self.next_ns = 0  # the deadline the next wait() waits for [ns]
        self.reset(start_ns)

    def reset(self, start_ns: int | None = None) -> None:
        """Restart the grid at ``start_ns`` [ns] (default: now); clear the counters."""
        start = self._clock() if start_ns is None else int(start_ns)
        self.next_ns = start + self.period_ns
        self.overruns = 0
        self.missed = 0

    def wait(self) -> int:
        """Wait for the next deadline; return the lateness [ns] (>= 0) and advance the deadline.

        If the deadline has already passed, return at once and count an overrun; if it passed by
        one period or more, ``skip_missed`` drops the ``lateness // period`` grid deadlines that
        passed too, so the next deadline is the first one in the future on the same grid.
        """
        deadline = self.next_ns
        now = self._clock()
        if now >= deadline:
            self.overruns += 1
            self.skip_missed(now)
            self.next_ns += self.period_ns
            return now - deadline
        bulk = deadline - now - self.spin_ns
        if bulk > 0:
            self._sleep(bulk * 1e-9)
        now = self._clock()
        while now < deadline:
            now = self._clock()
        self.next_ns = deadline + self.period_ns
        return now - deadline

    def skip_missed(self, now_ns: int | None = None) -> int:
        """Skip the grid deadlines after ``next_ns`` that are already at or before ``now_ns``
        [ns] (default: now). Count and return them; ``next_ns`` stays on the grid."""
        now = self._clock() if now_ns is None else now_ns
        n = max(0, (now - self.next_ns) // self.period_ns)
        self.next_ns += n * self.period_ns
        self.missed += n
        return n


class TickStats:
    """Per-tick timing in preallocated ring buffers of the last ``capacity`` ticks.

    Series (int64 [ns]): compute (read → write of one tick), round_trip (command sent → its
    answer seen), lateness (``Deadline.wait`` result). Counters: ticks, late (overruns), missed.
    """

    SERIES = ("compute", "round_trip", "lateness")

    def __init__(self, capacity: int = 60_000) -> None:
        if not _is_int(capacity) or capacity <= 0:
            raise ConfigError("capacity", f"must be an integer > 0, got {capacity!r}")
        self.capacity = int(capacity)
        self.compute_ns = np.zeros(self.capacity, dtype=np.int64)
        self.round_trip_ns = np.zeros(self.capacity, dtype=np.int64)
        self.lateness_ns = np.zeros(self.capacity, dtype=np.int64)
        self.ticks = 0
        self.late = 0
        self.missed = 0

    def record(
        self,
        compute_ns: int,
        round_trip_ns: int,
        lateness_ns: int,
        *,
        late: bool = False,
        missed: int = 0,
    ) -> None:
        """Record one tick [ns]; late: its deadline had passed (overrun); missed: deadlines
        skipped before it."""
        i = self.ticks % self.capacity
        self.compute_ns[i] = compute_ns
        self.round_trip_ns[i] = round_trip_ns
        self.lateness_ns[i] = lateness_ns
        self.ticks += 1
        if late:
            self.late += 1
        self.missed += missed

    @property
    def count(self) -> int:
        """Ticks held in the buffers (at most ``capacity``)."""
        return min(self.ticks, self.capacity)

    def summary(self) -> dict[str, Any]:
        """{count, ticks, late, missed, and per series {p50, p99, p999, max} [us]} over the ticks
        held; percentiles are NaN when empty."""
        n = self.count
        out: dict[str, Any] = {
            "count": n,
            "ticks": self.ticks,
            "late": self.late,
            "missed": self.missed,
        }
        for name, buf in zip(
            self.SERIES, (self.compute_ns, self.round_trip_ns, self.lateness_ns), strict=True
        ):
            if n == 0:
                out[name] = dict.fromkeys(("p50", "p99", "p999", "max"), float("nan"))
                continue
            data = buf[:n]
            p50, p99, p999 = np.percentile(data, (50.0, 99.0, 99.9)) * 1e-3
            out[name] = {
                "p50": float(p50),
                "p99": float(p99),
                "p999": float(p999),
                "max": float(data.max()) * 1e-3,
            }
        return out


@dataclass(frozen=True)
class RealtimePolicy:
    """What the loop thread asks of the OS, applied once before the loop, from that thread.

    mode: "enforce" (a failure to get what was asked raises ConfigError naming the field) or
    "ignore" (failures are recorded in the report); cpu: pin the thread to this CPU (None: leave);
    fifo_priority: SCHED_FIFO at this priority, 1-99 (None: leave); gc: "freeze" (collect, then
    ``gc.freeze()`` so objects built during configuration are never scanned again), "disable"
    (``gc.disable()``: no automatic collection in the loop) or "default" (leave as is).
    """

    mode: Literal["enforce", "ignore"] = "ignore"
    cpu: int | None = None
    fifo_priority: int | None = None
    gc: Literal["freeze", "disable", "default"] = "default"

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError("mode", f"must be one of {MODES}, got {self.mode!r}")
        if self.gc not in GC_POLICIES:
            raise ConfigError("gc", f"must be one of {GC_POLICIES}, got {self.gc!r}")
        if self.cpu is not None and (not _is_int(self.cpu) or self.cpu < 0):
            raise ConfigError("cpu", f"must be a CPU index >= 0 or None, got {self.cpu!r}")
        p = self.fifo_priority
        if p is not None and (not _is_int(p) or not 1 <= p <= 99):
            raise ConfigError("fifo_priority", f"must be in 1..99 or None, got {p!r}")

    def apply(self) -> dict[str, Any]:
        """Apply the policy to the calling thread. Returns a report:
        {"mode": ..., "<field>": {"asked", "obtained", "ok", "error"}} for cpu, fifo_priority, gc.
        """
        report: dict[str, Any] = {"mode": self.mode}
        for field, step in (
            ("cpu", self._apply_cpu),
            ("fifo_priority", self._apply_fifo),
            ("gc", self._apply_gc),
        ):
            asked = getattr(self, field)
            error: str | None = None
            try:
                step()
            except (OSError, AttributeError, ValueError) as e:
                error = f"{type(e).__name__}: {e}"
            obtained = _obtained(field)
            ok = error is None
            report[field] = {"asked": asked, "obtained": obtained, "ok": ok, "error": error}
            if not ok and self.mode == "enforce":
                raise ConfigError(field, f"asked {asked!r}, obtained {obtained!r} ({error})")
        return report

    def _apply_cpu(self) -> None:
        if self.cpu is None:
            return
        os.sched_setaffinity(0, {self.cpu})
        if os.sched_getaffinity(0) != {self.cpu}:
            raise OSError(f"affinity is {sorted(os.sched_getaffinity(0))} after setting")

    def _apply_fifo(self) -> None:
        if self.fifo_priority is None:
            return
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.fifo_priority))

    def _apply_gc(self) -> None:
        if self.gc == "freeze":
            gc_module.collect()
            gc_module.freeze()
        elif self.gc == "disable":
            gc_module.disable()


def _is_int(x: object) -> bool:
    return isinstance(x, int | np.integer) and not isinstance(x, bool)


def _obtained(field: str) -> object:
    """What the calling thread has now for ``field`` (None where the OS cannot tell)."""
    try:
        if field == "cpu":
            return sorted(os.sched_getaffinity(0))
        if field == "fifo_priority":
            policy = os.sched_getscheduler(0)
            name = "SCHED_FIFO" if policy == os.SCHED_FIFO else f"policy {policy}"
            return {"policy": name, "priority": os.sched_getparam(0).sched_priority}
    except (OSError, AttributeError):
        return None
    return {"enabled": gc_module.isenabled(), "frozen": gc_module.get_freeze_count()}
