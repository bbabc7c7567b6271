"""Timing: deadline grid and missed cycles on a fake clock, TickStats against np.percentile,
RealtimePolicy reporting. No assertion here depends on the real clock's speed."""

from __future__ import annotations

import gc
import os

import numpy as np
import pytest

from daemon.errors import ConfigError
from daemon.timing import Deadline, RealtimePolicy, TickStats

P = 1_000_000  # period [ns]


class FakeClock:
    """Time [ns] that advances by ``step_ns`` on every read and by exactly the slept time."""

    def __init__(self, start_ns: int = 0, step_ns: int = 1_000) -> None:
        self.now = start_ns
        self.step_ns = step_ns
        self.sleeps: list[float] = []

    def __call__(self) -> int:
        self.now += self.step_ns
        return self.now

    def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        self.now += round(s * 1e9)

    def work(self, ns: int) -> None:
        self.now += ns


def deadline(clock: FakeClock, **kw) -> Deadline:
    return Deadline(P, clock=clock, sleep=clock.sleep, start_ns=0, **kw)


def test_deadline_wakes_at_or_after_each_grid_deadline():
    clock = FakeClock()
    d = deadline(clock)
    for k in range(1, 6):
        lateness = d.wait()
        assert clock.now >= k * P
        assert lateness == clock.now - k * P
        assert lateness >= 0
        clock.work(200_000)
    assert d.overruns == 0
    assert d.missed == 0


def test_deadline_stays_on_grid_after_a_delay():
    clock = FakeClock()
    d = deadline(clock)
    d.wait()  # k = 1
    clock.work(1_400_000)  # the tick overran: now past deadline 2
    lateness = d.wait()
    assert lateness == clock.now - 2 * P
    assert d.overruns == 1
    assert d.next_ns == 3 * P  # on the grid, not now + period
    d.wait()
    assert clock.now >= 3 * P
    assert clock.now < 3 * P + 10_000
    assert d.next_ns % P == 0


def test_deadline_counts_missed_cycles_and_realigns():
    clock = FakeClock()
    d = deadline(clock)
    d.wait()  # k = 1
    clock.work(int(3.5 * P))  # now ~ 4.5 P: deadlines 2, 3, 4 passed
    lateness = d.wait()
    assert lateness == clock.now - 2 * P
    assert d.overruns == 1
    assert d.missed == 2  # deadlines 3 and 4 skipped; the late wait served deadline 2
    assert d.next_ns == 5 * P
    assert d.next_ns > clock.now
    d.wait()
    assert 5 * P <= clock.now < 5 * P + 10_000


def test_deadline_late_by_less_than_a_period_misses_nothing():
    clock = FakeClock()
    d = deadline(clock)
    d.wait()
    clock.work(int(1.9 * P))
    d.wait()
    assert (d.overruns, d.missed) == (1, 0)
    assert d.next_ns == 3 * P


def test_skip_missed_is_a_noop_when_on_time():
    clock = FakeClock()
    d = deadline(clock)
    assert d.skip_missed() == 0
    assert d.next_ns == P


def test_deadline_sleeps_the_bulk_and_spins_the_rest():
    clock = FakeClock(step_ns=1_000)
    d = deadline(clock, spin_ns=150_000)
    d.wait()
    assert len(clock.sleeps) == 1
    # first read at 1 us: sleep until 150 us before the deadline
    assert clock.sleeps[0] == pytest.approx((P - 1_000 - 150_000) * 1e-9)


def test_deadline_with_zero_spin_does_not_spin_past_sleep():
    clock = FakeClock(step_ns=1)
    d = deadline(clock, spin_ns=0)
    lateness = d.wait()
    assert 0 <= lateness <= 2


def test_deadline_on_real_clock_keeps_grid():
    d = Deadline(200_000)
    start = d.next_ns - d.period_ns
    for _ in range(3):
        assert d.wait() >= 0
    assert (d.next_ns - start) % d.period_ns == 0


@pytest.mark.parametrize("period", [0, -1, 1.5, "1000"])
def test_deadline_rejects_bad_period(period):
    with pytest.raises(ConfigError) as e:
        Deadline(period)
    assert e.value.field == "period_ns"


def test_tickstats_percentiles_match_numpy():
    rng = np.random.default_rng(7)
    compute = rng.integers(50_000, 400_000, 5_000)
    rtt = rng.integers(100_000, 900_000, 5_000)
    late = rng.integers(0, 80_000, 5_000)
    stats = TickStats(10_000)
    for c, r, la in zip(compute, rtt, late, strict=True):
        stats.record(int(c), int(r), int(la))
    s = stats.summary()
    assert s["count"] == 5_000
    for name, data in (("compute", compute), ("round_trip", rtt), ("lateness", late)):
        p50, p99, p999 = np.percentile(data, [50, 99, 99.9]) / 1e3
        assert s[name]["p50"] == pytest.approx(p50)
        assert s[name]["p99"] == pytest.approx(p99)
        assert s[name]["p999"] == pytest.approx(p999)
        assert s[name]["max"] == pytest.approx(data.max() / 1e3)


def test_tickstats_ring_keeps_the_last_capacity_ticks():
    stats = TickStats(100)
    for i in range(250):
        stats.record(i * 1_000, 0, 0)
    s = stats.summary()
    assert (s["count"], s["ticks"]) == (100, 250)
    assert s["compute"]["max"] == pytest.approx(249.0)
    assert s["compute"]["p50"] == pytest.approx(np.percentile(np.arange(150, 250), 50))


def test_tickstats_counts_late_and_missed():
    stats = TickStats(10)
    stats.record(1, 1, 0)
    stats.record(1, 1, 500_000, late=True)
    stats.record(1, 1, 2_500_000, late=True, missed=2)
    s = stats.summary()
    assert (s["late"], s["missed"]) == (2, 2)


def test_tickstats_empty_summary_is_nan():
    s = TickStats(10).summary()
    assert s["count"] == 0
    assert np.isnan(s["lateness"]["p99"])


@pytest.fixture
def restore_gc():
    enabled = gc.isenabled()
    yield
    gc.unfreeze()
    if enabled:
        gc.enable()


@pytest.fixture
def os_refuses(monkeypatch):
    """Affinity and scheduler calls fail as for an unprivileged user (nothing changes)."""

    def refuse(*_args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setaffinity", refuse, raising=False)
    monkeypatch.setattr(os, "sched_setscheduler", refuse, raising=False)


def test_realtime_policy_ignore_mode_never_raises_and_reports(os_refuses, restore_gc):
    report = RealtimePolicy(mode="ignore", cpu=0, fifo_priority=80, gc="freeze").apply()
    assert report["mode"] == "ignore"
    assert report["cpu"]["asked"] == 0
    assert report["cpu"]["ok"] is False
    assert "PermissionError" in report["cpu"]["error"]
    assert report["fifo_priority"]["asked"] == 80
    assert report["fifo_priority"]["ok"] is False
    assert report["gc"]["ok"] is True
    assert report["gc"]["obtained"]["frozen"] > 0


def test_realtime_policy_ignore_mode_without_os_support(monkeypatch, restore_gc):
    monkeypatch.delattr(os, "sched_setaffinity", raising=False)
    monkeypatch.delattr(os, "sched_getaffinity", raising=False)
    monkeypatch.delattr(os, "sched_setscheduler", raising=False)
    report = RealtimePolicy(mode="ignore", cpu=0, fifo_priority=10, gc="disable").apply()
    assert report["cpu"]["ok"] is False
    assert report["cpu"]["obtained"] is None
    assert report["fifo_priority"]["ok"] is False
    assert report["gc"]["obtained"]["enabled"] is False


@pytest.mark.parametrize(
    ("kwargs", "field"), [({"cpu": 0}, "cpu"), ({"fifo_priority": 50}, "fifo_priority")]
)
def test_realtime_policy_enforce_mode_raises_naming_the_field(os_refuses, kwargs, field):
    with pytest.raises(ConfigError) as e:
        RealtimePolicy(mode="enforce", **kwargs).apply()
    assert e.value.field == field


def test_realtime_policy_default_asks_nothing():
    report = RealtimePolicy().apply()
    assert all(report[f]["ok"] for f in ("cpu", "fifo_priority", "gc"))
    assert report["cpu"]["asked"] is None


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"mode": "strict"}, "mode"),
        ({"gc": "off"}, "gc"),
        ({"cpu": -1}, "cpu"),
        ({"fifo_priority": 0}, "fifo_priority"),
        ({"fifo_priority": 100}, "fifo_priority"),
    ],
)
def test_realtime_policy_rejects_bad_values(kwargs, field):
    with pytest.raises(ConfigError) as e:
        RealtimePolicy(**kwargs)
    assert e.value.field == field
