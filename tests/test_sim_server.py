"""The robot server as a process, Zenoh front-end: lockstep ticks, bad input, HOLD, real time.

Each test starts ``python -m sim_server.main`` on a free loopback port and talks to it with a
small zenoh client; waits are on conditions (a message seen, the process ended) with timeouts.
"""

from __future__ import annotations

import json
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from simproc import SimProcess

from experiments.transport import free_port
from protocol import keys, wire
from protocol.messages import CommandMode, JointState, Quality, SessionState, TorqueCommand
from sim_server.link_quality import LinkQuality
from sim_server.plant import Plant
from sim_server.scenarios import PlantConfig

ROOT = Path(__file__).resolve().parents[1]
Q0 = [0.0, 0.9, 0.0, -1.4, 0.0, 0.84, 0.0]
TIMEOUT = 10.0



@pytest.fixture
def scenario(tmp_path: Path) -> Path:
    """A bare arm without noise or friction: gravity compensation holds it exactly."""
    p = tmp_path / "bare.json"
    p.write_text(json.dumps({"name": "bare", "duration_s": 1.0, "task": {"q0": Q0}, "plant": {}}))
    return p


Server = SimProcess


class Client:
    """A controller stand-in: receives states and truth, answers with gravity compensation."""

    def __init__(self, endpoint: str, answer_in_callback: bool = False) -> None:
        self.session = zenoh.open(keys.zenoh_config("peer", connect=[endpoint]))
        self.states: queue.Queue[JointState] = queue.Queue()
        self.truth: queue.Queue[dict[str, Any]] = queue.Queue()
        self._model = Plant(PlantConfig())
        self._seq = 0
        self._lock = threading.Lock()
        self.pub = self.session.declare_publisher(keys.command_key())
        on_state = self._answer_now if answer_in_callback else self._queue_state
        self._subs = [
            self.session.declare_subscriber(keys.state_key(), on_state),
            self.session.declare_subscriber(
                keys.truth_key(), lambda s: self.truth.put(wire.decode_status(s.payload.to_bytes()))
            ),
        ]

    def _queue_state(self, sample: Any) -> None:
        self.states.put(wire.decode_state(sample.payload.to_bytes()))

    def _answer_now(self, sample: Any) -> None:
        self.answer(wire.decode_state(sample.payload.to_bytes()))

    def next_state(self, timeout: float = TIMEOUT) -> JointState:
        return self.states.get(timeout=timeout)

    def next_new(self, seq: int) -> JointState:
        """The next state with a sequence number other than ``seq`` (skips re-sends)."""
        while (s := self.next_state()).seq == seq:
            pass
        return s

    def truth_for(self, seq: int) -> dict[str, Any]:
        """The ground-truth message of cycle ``seq`` (waits for it)."""
        while True:
            t = self.truth.get(timeout=TIMEOUT)
            if t["seq"] == seq:
                return t

    def answer(self, state: JointState, mode: CommandMode = CommandMode.TORQUE) -> None:
        with self._lock:
            tau = self._model.box_gravity(state.q)
            cmd = TorqueCommand(seq=self._seq, state_seq=state.seq, tau=tau, mode=mode)
            self._seq += 1
            self.pub.put(wire.encode_command(cmd))

    def close(self) -> None:
        self.session.close()


def test_link_quality_from_answer_rate_and_latency() -> None:
    link = LinkQuality(window=100, period_ns=1_000_000)
    assert link.quality == Quality.UNACCEPTABLE  # nothing answered yet
    for _ in range(100):
        link.record(True, 100_000)
    assert link.quality == Quality.PERFECT and link.latency_s == pytest.approx(1e-4)
    for _ in range(3):
        link.record(False, -1)
    assert link.quality == Quality.OK and link.miss_counter == 3
    for _ in range(10):
        link.record(False, -1)
    assert link.quality == Quality.BAD and link.answer_rate == pytest.approx(0.87)
    for _ in range(100):
        link.record(True, 700_000)  # slow answers: latency above half a period
    assert link.quality == Quality.OK
    lockstep = LinkQuality(timing=False)
    lockstep.record(True, 50_000_000)
    assert lockstep.quality == Quality.PERFECT


def test_bad_option_exits_2_naming_it(scenario: Path) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "sim_server.main", "--scenario", str(scenario), "--hold-after", "0"],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )
    assert r.returncode == 2
    assert "--hold-after" in r.stderr


@pytest.mark.parametrize("args", [
    ("--frontend", "fri", "--timestamp-start", "nan"),
    ("--frontend", "fri", "--timestamp-start", "-1"),
    ("--timestamp-start", "5"),  # fri only
])
def test_bad_timestamp_start_exits_2_naming_it(scenario: Path, args: tuple[str, ...]) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "sim_server.main", "--scenario", str(scenario), *args],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )
    assert r.returncode == 2
    assert "--timestamp-start" in r.stderr


def test_lockstep_one_tick_per_command_bad_input_dropped_hold_holds(scenario: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    server = Server("--scenario", str(scenario), "--lockstep", "--listen", endpoint,
                    "--duration", "0.2", "--seq-start", "100")
    client = None
    try:
        server.wait_ready()
        client = Client(endpoint)
        # Until the first command the initial state is re-published (same seq, time 0).
        s0 = client.next_state()
        again = client.next_state()
        assert (s0.seq, again.seq, s0.t_ns, again.t_ns) == (100, 100, 0, 0)
        assert s0.state == SessionState.CMD
        np.testing.assert_allclose(s0.q, Q0)
        # Garbage and a command answering another state are dropped: time does not advance.
        client.pub.put(b"\x93not a command")
        client.pub.put(wire.encode_command(TorqueCommand(seq=0, state_seq=107, tau=np.zeros(7))))
        s = client.next_state()
        assert s.seq == s0.seq and s.t_ns == 0
        prev = s0
        client.answer(prev)
        for i in range(150):  # 100 torque cycles, then 50 HOLD cycles
            s = client.next_new(prev.seq)
            assert s.seq == prev.seq + 1 and s.t_ns == prev.t_ns + 1_000_000
            client.answer(s, CommandMode.TORQUE if i < 100 else CommandMode.HOLD)
            prev = s
        assert prev.state == SessionState.CMD  # HOLD is a command: the session stays CMD
        first, held = client.truth_for(s0.seq), client.truth_for(prev.seq)
        assert first["t_ns"] == 0 and not first["stopped"]
        assert held["t_ns"] == prev.t_ns and held["stopped"] and not held["limit_exceeded"]
        np.testing.assert_allclose(held["q"], Q0, atol=1e-6)
        # TORQUE again releases the hold; answer until the server ends at 200 steps.
        while server.proc.poll() is None:
            try:
                s = client.next_state(timeout=0.5)
            except queue.Empty:
                continue
            client.answer(s)
        summary = server.summary()
    finally:
        if client is not None:
            client.close()
        server.kill()
    assert summary["mode"] == "lockstep" and summary["frontend"] == "zenoh"
    assert summary["steps"] == 200 and summary["commands"] == 200 and summary["cycles"] == 200
    assert summary["t_s"] == pytest.approx(0.2)
    assert summary["malformed"] == 1 and summary["stale"] >= 1
    assert summary["late"] == 0 and summary["missed"] == 0
    assert summary["republished"] >= 1
    assert summary["held_cycles"] == 50
    assert summary["truth_published"] >= 200  # the client subscribes to the ground truth
    assert summary["stopped"] is False and summary["state"] == "CMD"
    assert summary["rtt_p50_us"] > 0 and summary["rtt_max_us"] >= summary["rtt_p99_us"]


def test_realtime_runs_at_about_1khz(scenario: Path, tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    stats = tmp_path / "stats.json"
    trace = tmp_path / "trace.npz"
    server = Server("--scenario", str(scenario), "--listen", endpoint, "--duration", "1.0",
                    "--stats", str(stats), "--trace", str(trace))
    client = None
    try:
        server.wait_ready()
        client = Client(endpoint, answer_in_callback=True)
        summary = server.summary(timeout=30)
    finally:
        if client is not None:
            client.close()
        server.kill()
    assert summary["mode"] == "realtime"
    assert summary["steps"] == 1000
    assert 200 < summary["cycles_per_s"] < 1100  # sanity only: the machine may be loaded
    assert summary["commands"] > 200
    assert json.loads(stats.read_text()) == summary
    with np.load(trace) as tr:
        assert tr["q"].shape == (summary["cycles"], 7)
        assert int(tr["stepped"].sum()) == 1000
        assert np.all(np.diff(tr["seq"]) == 1)


def test_the_robots_clock_runs_whether_or_not_physics_steps(scenario: Path) -> None:
    """As a KUKA box's timestamp: t_ns is cycles x period from the first state, also before the
    first command (physics not started), so the daemon's sequence check sees a clock that
    advances with the counter."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    server = Server("--scenario", str(scenario), "--listen", endpoint, "--duration", "5")
    client = None
    try:
        server.wait_ready()
        client = Client(endpoint)
        states = [client.next_state() for _ in range(30)]
    finally:
        if client is not None:
            client.close()
        server.kill()
    seq = np.array([s.seq for s in states])
    t_ns = np.array([s.t_ns for s in states])
    assert np.all(np.diff(seq) >= 1) and seq[-1] - seq[0] >= 29
    np.testing.assert_array_equal(t_ns - t_ns[0], (seq - seq[0]) * 1_000_000)
    np.testing.assert_array_equal(states[-1].q, states[0].q)  # no physics yet: the arm rests


def test_realtime_missing_commands_hold_in_mon_and_fresh_commands_resume(scenario: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    server = Server("--scenario", str(scenario), "--listen", endpoint, "--hold-after", "2")
    client = None
    seen: dict[str, list[JointState]] = {"answering": [], "silent": [], "again": []}
    try:
        server.wait_ready()
        client = Client(endpoint)
        end = time.monotonic() + 30
        phase = "answering"
        while time.monotonic() < end:
            s = client.next_state()
            while not client.states.empty():  # answer only the newest state
                s = client.next_state()
            seen[phase].append(s)
            if phase == "answering" and len(seen[phase]) >= 50:
                phase = "silent"
            elif phase == "silent" and any(x.state == SessionState.MON for x in seen[phase][-5:]):
                if len(seen[phase]) >= 20:
                    phase = "again"
            elif phase == "again" and seen[phase][-1].state == SessionState.CMD:
                break
            if phase != "silent":
                client.answer(s)
        truth = client.truth_for(client.next_state().seq)
        server.proc.send_signal(signal.SIGTERM)
        summary = server.summary()
    finally:
        if client is not None:
            client.close()
        server.kill()
    trail = {k: "".join(x.state.name[0] for x in v) for k, v in seen.items()}  # C and M
    assert seen["silent"][-1].state == SessionState.MON, trail
    assert seen["again"][-1].state == SessionState.CMD, trail
    assert not truth["stopped"], (trail, truth)  # the fresh TORQUE released the hold
    assert summary["missed"] >= 20 and summary["reason"] == "commands lost", (trail, summary)
    assert summary["held_cycles"] > 0
