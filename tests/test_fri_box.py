"""The robot server's FRI 1.x box and its session (MON, CMD, fallbacks, quality, sequence
counters, timestamps), driven by a minimal remote written from the byte layout.

The client here uses plain ``struct`` on the offsets of KUKA's friComm.h (not ``protocol.fri``):
it receives 916-byte MSRs, answers 376-byte CMDs echoing sendSeqCount in reflSeqCount with
jntPos = cmdJntPos + cmdJntPosFriOffset and zero addJntTrq. Waits have timeouts, no bare sleeps.
The box's joint impedance law and its rules on jntPos, stiffness and damping in CMD:
``tests/test_fri_box_cmd.py``.
"""

from __future__ import annotations

import json
import signal
import socket
import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from simproc import SimProcess

from experiments.transport import free_port

ROOT = Path(__file__).resolve().parents[1]
Q0 = [0.0, 0.9, 0.0, -1.4, 0.0, 0.84, 0.0]

MSR_SIZE, CMD_SIZE = 916, 376
MSR_ID, CMD_ID = 0x2006, 0x1005
MON, CMD = 1, 2
UNACCEPTABLE, BAD, PERFECT = 0, 1, 3
CMD_FORMAT = "<4H16f16i2HI7f12f7f6f7f7f6f6f"
TORQUE_FLAGS = 0x0001 | 0x0004 | 0x0010 | 0x0020  # JNTPOS | JNTTRQ | JNTSTIFF | JNTDAMP


@dataclass
class Msr:
    """The MSR fields this test reads, at their friComm.h byte offsets."""

    send_seq: int
    refl_seq: int
    packet_size: int
    datagram_id: int
    timestamp: float
    state: int
    quality: int
    sample_times: tuple[float, float]
    answer_rate: float
    miss_rate: float
    miss_counter: int
    power: int
    control: int
    error: int
    msr_jnt_pos: tuple[float, ...]
    cmd_jnt_pos: tuple[float, ...]
    cmd_jnt_pos_offset: tuple[float, ...]
    gravity: tuple[float, ...]

    @staticmethod
    def parse(b: bytes) -> Msr:
        send, refl, size, did = struct.unpack_from("<4H", b, 0)
        ts, state, quality, t_msr, t_cmd = struct.unpack_from("<fHhff", b, 140)
        answer_rate, _latency, _jitter, miss_rate, miss_counter = struct.unpack_from("<4fI", b, 160)
        power, control, error, _warning = struct.unpack_from("<4H", b, 180)
        return Msr(
            send, refl, size, did, ts, state, quality, (t_msr, t_cmd), answer_rate, miss_rate,
            miss_counter, power, control, error,
            struct.unpack_from("<7f", b, 216),  # msrJntPos
            struct.unpack_from("<7f", b, 292),  # cmdJntPos (after msrCartPos[12])
            struct.unpack_from("<7f", b, 320),  # cmdJntPosFriOffset
            struct.unpack_from("<7f", b, 888),  # gravity
        )


def cmd_datagram(send_seq: int, msr: Msr) -> bytes:
    """A torque-mode CMD answering ``msr``: jntPos mirrored, zero stiffness, damping, torque."""
    jnt_pos = [a + b for a, b in zip(msr.cmd_jnt_pos, msr.cmd_jnt_pos_offset, strict=True)]
    values: list[Any] = [send_seq, msr.send_seq, CMD_SIZE, CMD_ID]
    values += [0.0] * 16 + [0] * 16 + [0, 0]  # KRL block, fill
    values += [TORQUE_FLAGS, *jnt_pos] + [0.0] * (12 + 7 + 6 + 7 + 7 + 6 + 6)
    return struct.pack(CMD_FORMAT, *values)


@pytest.fixture
def scenario(tmp_path: Path) -> Path:
    """A bare arm without noise or friction: the box's gravity model holds it exactly."""
    p = tmp_path / "bare.json"
    p.write_text(json.dumps({"name": "bare", "duration_s": 1.0, "task": {"q0": Q0}, "plant": {}}))
    return p



class Box(SimProcess):
    """``python -m sim_server.main --frontend fri`` in a subprocess, sending to ``client``."""

    def __init__(self, client: socket.socket, scenario: Path, *args: str) -> None:
        port = client.getsockname()[1]
        super().__init__("--scenario", str(scenario), "--frontend", "fri",
                         "--remote", f"127.0.0.1:{port}", "--listen",
                         f"tcp/127.0.0.1:{free_port()}", *args)


def _recv_msr(client: socket.socket, box: Box, deadline: float) -> tuple[bytes, Any] | None:
    """The next datagram and its sender; None once the box process has ended."""
    while time.monotonic() < deadline:
        try:
            return client.recvfrom(2048)
        except TimeoutError:
            if box.proc.poll() is not None:
                return None
    raise AssertionError("no MSR before the deadline: " + "".join(box.stderr))


def lockstep_msrs(client: socket.socket, box: Box) -> Iterator[tuple[Msr, Any]]:
    """Each new MSR of a lockstep box (its re-sends skipped) with its sender, until the box
    process ends (30 s at most)."""
    deadline = time.monotonic() + 30
    last: Msr | None = None
    while (got := _recv_msr(client, box, deadline)) is not None:
        data, addr = got
        assert len(data) == MSR_SIZE
        msr = Msr.parse(data)
        if last is not None and msr.send_seq == last.send_seq:
            continue  # a lockstep re-send of the MSR already answered
        last = msr
        yield msr, addr


@pytest.fixture
def client() -> Any:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.2)
    yield s
    s.close()


def test_lockstep_handshake_mon_to_cmd_seq_wrap_and_bad_datagrams(
    client: socket.socket, scenario: Path
) -> None:
    box = Box(client, scenario, "--lockstep", "--perfect-cycles", "20", "--seq-start", "65530",
              "--duration", "0.05")
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind(("127.0.0.1", 0))
    msrs: list[Msr] = []
    my_seq = 7
    try:
        for msr, addr in lockstep_msrs(client, box):
            msrs.append(msr)
            if len(msrs) == 3:  # junk from the remote, a valid CMD from a stranger
                client.sendto(b"\x00" * 100, addr)
                stranger.sendto(cmd_datagram(0, msr), addr)
            client.sendto(cmd_datagram(my_seq, msr), addr)
            my_seq = (my_seq + 1) & 0xFFFF
        summary = box.summary()
    finally:
        stranger.close()
        box.kill()
    assert all(m.packet_size == MSR_SIZE and m.datagram_id == MSR_ID for m in msrs)
    seqs = [m.send_seq for m in msrs]
    assert seqs[0] == 65530
    assert all(b == (a + 1) & 0xFFFF for a, b in zip(seqs, seqs[1:], strict=False))
    assert 0 in seqs  # wrapped at 16 bits
    assert msrs[0].refl_seq == 0 and all(m.refl_seq == (7 + i - 1) & 0xFFFF
                                         for i, m in enumerate(msrs) if i > 0)
    states = [m.state for m in msrs]
    assert states[:20] == [MON] * 20 and states[20:] == [CMD] * (len(msrs) - 20)
    assert msrs[0].quality == UNACCEPTABLE and msrs[1].quality == PERFECT
    assert len(msrs) == 20 + 50  # 20 MON cycles, then 0.05 s of CMD
    m = msrs[-1]
    assert (m.power, m.control, m.error) == (0x7F, 3, 0)
    assert m.sample_times == pytest.approx((0.001, 0.001))
    assert m.timestamp == pytest.approx(0.069, abs=1e-6)
    assert m.answer_rate == 1.0 and m.miss_counter == 0
    assert np.linalg.norm(m.gravity) > 1.0
    # Zero addJntTrq in CMD: the box's gravity model holds the bare arm where it was.
    q = np.array([x.msr_jnt_pos for x in msrs])
    np.testing.assert_allclose(q, np.broadcast_to(Q0, q.shape), atol=1e-5)
    assert summary["frontend"] == "fri" and summary["mode"] == "lockstep"
    assert summary["steps"] == 50 and summary["cycles"] == 70
    assert summary["malformed"] == 1 and summary["foreign"] == 1
    assert summary["cmd_entries"] == 1 and summary["fallbacks"] == 0
    assert summary["stopped"] is False and summary["state"] == "CMD"


def test_realtime_quality_degrades_and_box_falls_back_to_mon(
    client: socket.socket, scenario: Path
) -> None:
    # A 4 ms box cycle (FRI allows 1-100 ms) keeps the test robust on a loaded machine.
    box = Box(client, scenario, "--perfect-cycles", "50", "--hold-after", "2", "--cycle-ms", "4")
    after_stop: list[Msr] = []
    cmd_seen = 0
    my_seq = 0
    try:
        deadline = time.monotonic() + 30
        while len(after_stop) < 60:
            got = _recv_msr(client, box, deadline)
            assert got is not None, "".join(box.stderr)
            data, addr = got
            msr = Msr.parse(data)
            if cmd_seen < 50:
                cmd_seen += msr.state == CMD
                client.sendto(cmd_datagram(my_seq, msr), addr)
                my_seq = (my_seq + 1) & 0xFFFF
            else:
                after_stop.append(msr)  # stopped answering
        box.proc.send_signal(signal.SIGTERM)
        summary = box.summary()
    finally:
        box.kill()
    assert after_stop[0].sample_times == pytest.approx((0.004, 0.004))
    states = [m.state for m in after_stop]
    assert MON in states[:10]  # commands lost after 2 missing cycles (+ datagrams in flight)
    assert states[-1] == MON
    misses = [m.miss_counter for m in after_stop]
    assert misses == sorted(misses) and misses[-1] - misses[0] >= 50
    assert after_stop[-1].answer_rate < after_stop[0].answer_rate
    assert after_stop[-1].quality <= BAD
    assert summary["mode"] == "realtime" and summary["fallbacks"] >= 1
    assert summary["reason"] == "commands lost"
    assert summary["stopped"] is True and summary["state"] == "MON"
    assert summary["limit_exceeded"] is False


def test_jntpos_not_mirroring_is_an_interpolation_error_back_to_mon(
    client: socket.socket, scenario: Path
) -> None:
    box = Box(client, scenario, "--lockstep", "--perfect-cycles", "5", "--duration", "0.02",
              "--listen", "none")  # no zenoh session at all: no ground truth
    msrs: list[Msr] = []
    try:
        for msr, addr in lockstep_msrs(client, box):
            msrs.append(msr)
            reply = bytearray(cmd_datagram(len(msrs), msr))
            if msr.state == CMD:  # jntPos (offset 144) 0.01 rad off the mirror on A1
                struct.pack_into("<f", reply, 144, msr.cmd_jnt_pos[0] + 0.01)
            client.sendto(bytes(reply), addr)
        summary = box.summary()
    finally:
        box.kill()
    states = [m.state for m in msrs]
    assert states[:6] == [MON] * 5 + [CMD]
    assert states[6:] == [MON] * (len(msrs) - 6)  # the error is latched: no second friStart
    assert msrs[6].error == 1 and msrs[-1].error == 1
    assert summary["mismatch"] >= 1 and summary["fallbacks"] == 1 and summary["error"] == 1
    assert summary["reason"].startswith("interpolation error") and summary["stopped"] is True


def test_box_keeps_commanding_at_bad_quality_and_falls_back_at_unacceptable() -> None:
    """Commanding is allowed from BAD up (fri1-protocol.md): a link rated BAD keeps the box in
    CMD; UNACCEPTABLE makes it fall back to MON and hold."""
    from protocol import fri, fri_commands
    from protocol.messages import Quality, SessionState
    from sim_server.fri_front import FriFrontend
    from sim_server.link_quality import LinkQuality
    from sim_server.plant import Plant
    from sim_server.scenarios import PlantConfig

    def box_in_cmd(misses: int) -> tuple[FriFrontend, Quality]:
        link = LinkQuality(window=100)
        for i in range(100):
            link.record(i >= misses, 100_000)  # the first `misses` cycles missed
        plant = Plant(PlantConfig(), q0=np.array(Q0))
        box = FriFrontend(plant, link, remote=("127.0.0.1", 9))
        box.prepare(0)
        msr = fri.decode_msr(box._datagram)
        cmd = fri_commands.torque_cmd(msr, np.zeros(7), 0)
        box.state, box._flags, box._cmd = SessionState.CMD, cmd.cmd_flags, cmd
        return box, link.quality

    box, quality = box_in_cmd(misses=10)
    assert quality == Quality.BAD
    tau = box.decide(answered=True)
    assert box.state == SessionState.CMD and tau is not None and not box.plant.stopped
    box, quality = box_in_cmd(misses=30)
    assert quality == Quality.UNACCEPTABLE
    box.decide(answered=True)
    assert box.state == SessionState.MON and box.plant.stopped
    assert box.reason == "quality UNACCEPTABLE"


def test_timestamp_start_1e5_gives_float32_timestamps(client: socket.socket,
                                                      scenario: Path) -> None:
    """A box up for 1e5 s: timestamp = float32(1e5 + n cycle), which steps by 7.8125 ms."""
    box = Box(client, scenario, "--lockstep", "--perfect-cycles", "5", "--duration", "0.03",
              "--timestamp-start", "100000", "--listen", "none")
    msrs: list[Msr] = []
    try:
        for msr, addr in lockstep_msrs(client, box):
            msrs.append(msr)
            client.sendto(cmd_datagram(len(msrs), msr), addr)
        box.summary()
    finally:
        box.kill()
    ts = np.array([m.timestamp for m in msrs])
    assert len(ts) == 5 + 30
    expected = np.float32(1e5 + np.arange(len(ts)) * 0.001)
    np.testing.assert_array_equal(ts.astype(np.float32), expected)
    assert set(np.diff(ts)) == {0.0, 0.0078125}
