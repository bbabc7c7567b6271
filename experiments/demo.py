"""``make demo``: experiment 1 with CA+eAVA, a Rerun recording, a short summary.

When the robot server and daemon processes are available (``--transport zenoh``) the demo runs
them over Zenoh on loopback; otherwise it runs in process and says so.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.demo")
    p.add_argument("--out", type=Path, default=Path("runs/demo"))
    p.add_argument("--transport", default="auto", choices=("auto", "inproc", "zenoh"))
    p.add_argument("--duration", type=float, default=10.0)
    args = p.parse_args(argv)
    from experiments.config import load

    exp = load("exp1")
    rrd = args.out / "exp1-ca-eava.rrd"
    transport = args.transport
    if transport == "auto":
        try:
            from experiments import transport as transport_mod  # noqa: F401

            transport = "zenoh"
        except ImportError:
            transport = "inproc"
    args.out.mkdir(parents=True, exist_ok=True)
    if transport == "zenoh":
        from experiments.transport import run_over_transport

        print("demo: robot server and daemon as two processes over Zenoh on 127.0.0.1 (lockstep)")
        r = run_over_transport(exp, "ca-eava", "zenoh", duration=args.duration, out=args.out,
                               rerun=f"save:{rrd}")
    else:
        from experiments.runner import run_experiment

        print("demo: in process (the robot server and daemon processes are not available)")
        r = run_experiment(exp, "ca-eava", duration=args.duration, out=args.out,
                           rerun=f"save:{rrd}", progress=sys.stderr.isatty())
    m = r.metrics
    print(f"experiment 1 (unknown 1.37 kg payload), CA+eAVA, {m['duration_s']:.1f} s simulated")
    print(f"  final tracking error  {m['final_q_err'] * 1e3:8.2f} mrad  (mean |q~| last second)")
    print(f"  peak torque           {m['max_tau_norm']:8.2f} Nm    (max |tau|)")
    m7 = float(r.trace["pi_hat"][-1, 60])
    m7_true = float(r.trace["pi_true"][60])
    print(f"  mass of link 7        {m7:8.3f} kg    (true {m7_true:.3f} kg, started at "
          f"{float(r.trace['pi_hat'][0, 60]):.3f})")
    print(f"  trace and metrics     {args.out}/trace.npz, {args.out}/metrics.json")
    print(f"open the recording with:  .venv/bin/rerun {rrd}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
