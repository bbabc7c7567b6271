"""make demo: server and daemon over Zenoh, a recording with the blueprint, a summary."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from rerun.chunk import RrdReader


def test_demo_runs_over_zenoh_and_saves_a_recording_with_the_blueprint(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    p = subprocess.run([sys.executable, "-m", "experiments.demo", "--duration", "0.5", "--out",
                        str(out)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "over Zenoh" in p.stdout
    for word in ("final tracking error", "peak torque", "mass of link 7", "rerun"):
        assert word in p.stdout
    rrd = out / "exp1-ca-eava.rrd"
    assert (out / "trace.npz").exists() and rrd.exists()
    assert len(RrdReader(str(rrd)).blueprints()) == 1
