"""eava bench --json prints the figures under the contract's keys (values are not asserted:
timing lives in benchmarks, not tests)."""

from __future__ import annotations

import json
import subprocess
import sys


def test_bench_json_has_the_contract_keys() -> None:
    p = subprocess.run([sys.executable, "-m", "experiments.cli", "bench", "--json", "--quick",
                        "--ticks", "200"], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    d = json.loads(p.stdout)
    for c in ("ca", "ava", "ca-ava", "ca-eava"):
        assert set(d["step_us"][c]) >= {"p50", "p99", "p999"}
        assert d["step_floor_ratio"][c] > 0
    assert d["lockstep_speed"]["inproc"] > 0
    for t in ("fri", "zenoh", "inproc"):
        assert set(d["cycle_us"][t]) >= {"p50", "p99", "p999"}
        assert d["cycle_floor_ratio"][t] > 0
        assert d["alloc_bytes_per_tick"][t] >= 0
        assert t in d["alloc_retained_bytes_per_tick"]
    assert isinstance(d["telemetry_us_per_tick"], float)
    assert set(d["fri_codec"]) >= {"decode_msr_us", "encode_cmd_us", "torque_cmd_encode_us"}
    assert all(v > 0 for v in d["fri_codec"].values())
    assert d["machine"]["cores"] >= 1 and "python" in d["machine"]


def test_realtime_floor_echoes_over_udp_zenoh_and_zenoh_tls() -> None:
    from experiments.transport_bench import realtime_floor

    for transport in ("udp", "zenoh", "zenoh_tls"):
        f = realtime_floor(transport, seconds=0.3)
        assert f["cycles"] == 300
        assert 0.0 <= f["in_time_fraction"] <= 1.0
        assert f["missed"] < 300, f  # the echo answered (timing itself is not asserted)
        assert f["rtt_p50_us"] > 0 and f["rtt_max_us"] >= f["rtt_p99_us"] >= f["rtt_p50_us"]


def test_realtime_over_tls_is_served_and_reported_like_tcp() -> None:
    from experiments.transport_bench import realtime

    r = realtime("zenoh_tls", seconds=1.0)
    assert r["commanded_s"] > 0 and r["cycles_from_first_answer"] > 0, r
    assert r["rtt_p50_us"] > 0 and r["rtt_max_us"] >= r["rtt_p99_us"] >= r["rtt_p50_us"]
