"""daemon.timing: TickStats against np.percentile, RealtimePolicy reporting. No assertion here
depends on the real clock's speed (the absolute-deadline clock is tested in test_clock.py)."""

from __future__ import annotations

import gc
import os

import numpy as np
import pytest

from daemon.errors import ConfigError
from daemon.timing import RealtimePolicy, TickStats


def test_tickstats_percentiles_match_numpy():
    compute = np.random.default_rng(7).integers(50_000, 400_000, 5_000)
    stats = TickStats(10_000)
    for c in compute:
        stats.record(int(c))
    s = stats.summary()
    assert (s["count"], s["ticks"]) == (5_000, 5_000)
    p50, p99, p999 = np.percentile(compute, [50, 99, 99.9]) / 1e3
    assert s["compute"]["p50"] == pytest.approx(p50)
    assert s["compute"]["p99"] == pytest.approx(p99)
    assert s["compute"]["p999"] == pytest.approx(p999)
    assert s["compute"]["max"] == pytest.approx(compute.max() / 1e3)


def test_tickstats_ring_keeps_the_last_capacity_ticks():
    stats = TickStats(100)
    for i in range(250):
        stats.record(i * 1_000)
    s = stats.summary()
    assert (s["count"], s["ticks"]) == (100, 250)
    assert s["compute"]["max"] == pytest.approx(249.0)
    assert s["compute"]["p50"] == pytest.approx(np.percentile(np.arange(150, 250), 50))


def test_tickstats_empty_summary_is_nan():
    s = TickStats(10).summary()
    assert s["count"] == 0
    assert np.isnan(s["compute"]["p99"])


@pytest.mark.parametrize("capacity", [0, -1, 1.5])
def test_tickstats_rejects_bad_capacity(capacity):
    with pytest.raises(ConfigError) as e:
        TickStats(capacity)
    assert e.value.field == "capacity"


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
