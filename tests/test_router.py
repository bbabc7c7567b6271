"""Beyond one machine: `eava sim` and `eava daemon` as two processes that meet only through a
Zenoh router-mode process on loopback (the daemon is given the router's address, never the
server's); a lockstep run of experiment 1 completes through it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from experiments.config import load
from experiments.transport import free_port

ROUTER = Path(__file__).resolve().parents[1] / "docker" / "zenoh-router.json5"
ROUTER_SCRIPT = """
import json, sys, threading, zenoh
cfg = zenoh.Config.from_file(sys.argv[1])
cfg.insert_json5("listen/endpoints", json.dumps([sys.argv[2]]))
cfg.insert_json5("connect/endpoints", json.dumps([sys.argv[3]]))
cfg.insert_json5("scouting/multicast/enabled", "false")
s = zenoh.open(cfg)
print("router ready", flush=True)
threading.Event().wait()
"""


def test_sim_and_daemon_processes_connect_through_a_router(tmp_path: Path) -> None:
    sim_port, router_port = free_port(), free_port()
    src = str(load("exp1").source)
    router = subprocess.Popen(
        [sys.executable, "-c", ROUTER_SCRIPT, str(ROUTER), f"tcp/127.0.0.1:{router_port}",
         f"tcp/127.0.0.1:{sim_port}"], stdout=subprocess.PIPE, text=True)
    sim = daemon = None
    try:
        assert router.stdout is not None and "router ready" in router.stdout.readline()
        sim = subprocess.Popen(
            [sys.executable, "-m", "experiments.cli", "sim", "--scenario", src, "--lockstep",
             "--duration", "0.5", "--listen", f"tcp/127.0.0.1:{sim_port}", "--stats",
             str(tmp_path / "sim.json")], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        daemon = subprocess.run(
            [sys.executable, "-m", "experiments.cli", "daemon", "--controller", "ca-eava",
             "--config", src, "--endpoint", f"zenoh://tcp/127.0.0.1:{router_port}",
             "--duration", "0.5", "--watchdog", "5", "--rate-limit", "1e6",
             "--summary", str(tmp_path / "daemon.json")],
            capture_output=True, text=True, timeout=180)
        assert daemon.returncode == 0, daemon.stdout[-2000:] + daemon.stderr[-2000:]
        summary = json.loads((tmp_path / "daemon.json").read_text())
        assert summary["commanded"] == 500 and not summary["stopped"]
        sim.wait(timeout=30)  # the server ends at its duration
        stats = json.loads((tmp_path / "sim.json").read_text())
        assert stats["steps"] == 500
    finally:
        for p in (sim, router):
            if p is not None and p.poll() is None:
                p.terminate()
                p.wait(timeout=10)
