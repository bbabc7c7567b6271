"""Transport figures for ``eava bench``: lockstep speed and the 1 kHz real-time loop over Zenoh and
FRI 1.x, with `eava sim` and `eava daemon` as two processes on 127.0.0.1.

- lockstep_speed.<transport>: simulated seconds per wall second of the server's cycle loop in
  lockstep (experiment 1, CA+eAVA), process start-up excluded;
- realtime.<transport>: the server at 1 kHz on absolute deadlines for ``seconds``:
  in_time_fraction (cycles answered before the next cycle, counted from the first answer),
  rtt_p50_us / rtt_p99_us / rtt_max_us (state sent -> answering command received, at the
  server), worst_late_us (the largest round trip beyond one period; 0 if none), and the counts.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from experiments.config import load
from experiments.transport import run_over_transport, wire_args

PERIOD_US = 1000.0


def lockstep_speed(transport: str, seconds: float = 4.0) -> float:
    r = run_over_transport(load("exp1"), "ca-eava", transport, duration=seconds)
    server = r.metrics["server"]
    return float(server["t_s"]) / float(server["wall_s"])


def realtime(transport: str, seconds: float = 30.0) -> dict[str, Any]:
    """Run the server in real time for ``seconds`` with the daemon answering; server figures."""
    work = Path(tempfile.mkdtemp(prefix=f"eava-rt-{transport}-"))
    src = str(load("exp1").source)
    stats, trace = work / "sim.json", work / "sim.npz"
    sim = [sys.executable, "-m", "experiments.cli", "sim", "--scenario", src, "--duration",
           f"{seconds}", "--stats", str(stats), "--trace", str(trace)]
    dmn = [sys.executable, "-m", "experiments.cli", "daemon", "--controller", "ca-eava",
           "--config", src, "--duration", f"{seconds + 60}", "--on-leave-cmd", "wait",
           "--watchdog", "0.5", "--summary", str(work / "daemon.json")]
    sim_wire, d_wire = wire_args(transport)
    sim += sim_wire
    dmn += d_wire
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with open(work / "daemon.log", "w") as dlog, open(work / "sim.log", "w") as slog:
        d = subprocess.Popen(dmn, stdout=dlog, stderr=subprocess.STDOUT, env=env)
        time.sleep(0.5) if transport == "fri" else None  # the daemon binds its UDP port first
        s = subprocess.Popen(sim, stdout=slog, stderr=subprocess.STDOUT, env=env)
        try:
            s.wait(timeout=seconds + 120)
        finally:
            for p in (s, d):
                if p.poll() is None:
                    p.send_signal(signal.SIGTERM)
                    try:
                        p.wait(timeout=10)
                    except subprocess.TimeoutExpired:
                        p.kill()
    st = json.loads(stats.read_text())
    with np.load(trace) as z:
        rtt_ns = z["rtt_ns"]
    answered = np.flatnonzero(rtt_ns >= 0)
    first = int(answered[0]) if answered.size else len(rtt_ns)
    window = rtt_ns[first:]
    rtt_us = window[window >= 0] * 1e-3
    in_time = float(np.count_nonzero((window >= 0) & (window * 1e-3 <= PERIOD_US)))
    return {
        "seconds": seconds,
        "cycles": int(len(rtt_ns)),
        "cycles_from_first_answer": int(len(window)),
        "in_time_fraction": in_time / max(1, len(window)),
        "missed": int(np.count_nonzero(window < 0)),
        "rtt_p50_us": float(np.percentile(rtt_us, 50)) if rtt_us.size else None,
        "rtt_p99_us": float(np.percentile(rtt_us, 99)) if rtt_us.size else None,
        "rtt_max_us": float(rtt_us.max()) if rtt_us.size else None,
        "worst_late_us": float(max(0.0, rtt_us.max() - PERIOD_US)) if rtt_us.size else None,
        "server_clock_late": st.get("clock_late"),
        "server_clock_missed": st.get("clock_missed"),
        "final_state": st.get("state"),
        "quality": st.get("quality"),
    }


def run(res: dict[str, Any], seconds: float = 60.0) -> dict[str, Any]:
    """The transport part of ``eava bench``."""
    out: dict[str, Any] = {"lockstep_speed": dict(res.get("lockstep_speed", {})), "realtime": {}}
    for tr in ("zenoh", "fri"):
        out["lockstep_speed"][tr] = lockstep_speed(tr)
        out["realtime"][tr] = realtime(tr, seconds)
    return out


if __name__ == "__main__":
    secs = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    print(json.dumps({t: realtime(t, secs) for t in ("zenoh", "fri")}, indent=2))
