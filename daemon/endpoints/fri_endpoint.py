"""The robot over KUKA FRI 1.x (UDP): the box sends an MSR each cycle, we answer one CMD.

``read`` receives MSRs on the bound port (default 127.0.0.1:49938). Only one sender is answered:
the configured ``peer``, or else the first sender of a valid MSR; datagrams from any other
address are counted (``foreign``) and dropped, undecodable ones (wrong size, id, non-finite
values) are counted (``malformed``) and dropped. When several MSRs are queued, every one feeds
the velocity estimator and only the newest is returned and answered (the others: ``skipped``).

MSR -> JointState: seq = sendSeqCount; t_ns = timestamp rounded to ns, made strictly increasing
(``nonmonotone`` counts the fixes; the box's float32 timestamp loses resolution with uptime:
61 us at 1000 s); q = msrJntPos; dq estimated from q (``daemon.velocity``, period from
desiredMsrSampleTime, reset on a sequence gap: ``gaps``); tau_msr = msrJntTrq;
tau_ext = estExtJntTrq; state, quality as the MSR's.

``write`` answers the last MSR, once (a second write for it is dropped: ``duplicate_writes``):
in CMD with a TORQUE command, ``torque_cmd`` with addJntTrq = tau - gravity (the box adds its own
gravity model to addJntTrq; the controller's tau is the full torque); otherwise (MON, OFF, or a
HOLD command) ``mirror_cmd`` with zero torque. Both mirror jntPos = cmdJntPos + cmdJntPosFriOffset.
Our sendSeqCount increments per packet (16-bit wrap); reflSeqCount echoes the MSR's.
"""

from __future__ import annotations

import logging
import socket
import time

import numpy as np

from daemon.errors import EndpointError
from daemon.velocity import DEFAULT_CUTOFF_HZ, DEFAULT_MAX_GAP, VelocityEstimator
from protocol.fri import (
    FRI_DEFAULT_PORT,
    FRI_STATE_CMD,
    FriDecodeError,
    FriMsr,
    decode_msr,
    encode_cmd,
    mirror_cmd,
    torque_cmd,
)
from protocol.messages import (
    QUALITIES,
    SESSION_STATES,
    CommandMode,
    JointState,
    TorqueCommand,
    trusted,
)
from protocol.robot import DT

log = logging.getLogger(__name__)

RECV_BUFFER = 2048  # > MSR size, so an oversized datagram is seen as such, not truncated to fit
MAX_PERIOD_S = 0.1  # FRI cycles are 1..100 ms; a desiredMsrSampleTime outside is ignored

Address = tuple[str, int]


def _resolve(host: str, port: int, what: str) -> tuple[socket.AddressFamily, Address]:
    """(family, numeric (host, port)) for a UDP address; EndpointError if it does not resolve."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
    except OSError as e:
        raise EndpointError(f"fri: {what} {host}:{port} does not resolve: {e}") from e
    family, _, _, _, sockaddr = infos[0]
    return family, (str(sockaddr[0]), int(sockaddr[1]))


class FriEndpoint:
    """Endpoint speaking FRI 1.x. host, port: where to bind [UDP] (port 0: any free port, see
    ``address``); peer: the only (host, port) answered (None: the first valid sender);
    cutoff_hz: velocity low-pass cutoff [Hz]; max_gap: longest gap bridged [periods]."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = FRI_DEFAULT_PORT,
        *,
        peer: Address | None = None,
        cutoff_hz: float = DEFAULT_CUTOFF_HZ,
        max_gap: int = DEFAULT_MAX_GAP,
    ) -> None:
        self.host = host
        self.port = port
        self._peer_option = peer
        self.peer: Address | None = None
        self.address: Address | None = None
        self.velocity = VelocityEstimator(cutoff_hz, DT, max_gap)
        self._sock: socket.socket | None = None
        self._last: FriMsr | None = None
        self._last_addr: Address | None = None
        self._answered = True
        self._send_seq = 0
        self._t_ns: int | None = None
        self._stats = {
            "states": 0, "commands": 0, "malformed": 0, "foreign": 0, "gaps": 0,
            "skipped": 0, "nonmonotone": 0, "duplicate_writes": 0,
        }

    # --- lifecycle -------------------------------------------------------------------------

    def open(self) -> None:
        """Bind the UDP socket."""
        if self._sock is not None:
            return
        family, bind_addr = _resolve(self.host, self.port, "bind address")
        if self._peer_option is not None:
            _, self.peer = _resolve(*self._peer_option, "peer")
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            sock.bind(bind_addr)
        except OSError as e:
            sock.close()
            raise EndpointError(f"fri: cannot bind UDP {self.host}:{self.port}: {e}") from e
        self._sock = sock
        self.address = sock.getsockname()[:2]
        log.info("fri: listening on UDP %s:%d", *self.address)

    def close(self) -> None:
        """Close the socket."""
        sock, self._sock = self._sock, None
        if sock is not None:
            sock.close()

    def __enter__(self) -> FriEndpoint:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- MSR in ----------------------------------------------------------------------------

    def _accept(self, data: bytes, addr: tuple) -> FriMsr | None:
        """The MSR in a datagram from ``addr``, or None (counted) if it is to be dropped."""
        sender = (str(addr[0]), int(addr[1]))
        if self.peer is not None and sender != self.peer:
            self._stats["foreign"] += 1
            return None
        try:
            msr = decode_msr(data)
        except FriDecodeError as e:
            self._stats["malformed"] += 1
            log.debug("fri: dropped a datagram from %s:%d: %s", *sender, e)
            return None
        if self.peer is None:
            self.peer = sender
            log.info("fri: answering the box at %s:%d", *sender)
        return msr

    def _ingest(self, msr: FriMsr) -> np.ndarray:
        """Feed one accepted MSR to the velocity estimator; its estimate [rad/s]."""
        period = msr.desired_msr_sample_time
        period = round(period, 6) if 0.0 < period <= MAX_PERIOD_S else DT
        self.velocity.set_period(period)
        self._stats["states"] += 1
        return self.velocity.update(msr.send_seq, msr.msr_jnt_pos)

    def _recv(self, timeout_s: float | None) -> tuple[bytes, tuple] | None:
        sock = self._sock
        if sock is None:
            raise EndpointError("fri: read on a closed endpoint")
        sock.settimeout(timeout_s)
        try:
            return sock.recvfrom(RECV_BUFFER)
        except (TimeoutError, BlockingIOError):
            return None
        except OSError as e:
            raise EndpointError(f"fri: receiving failed: {e}") from e

    def read(self, timeout_s: float) -> JointState | None:
        """The newest MSR from the peer as a JointState, waiting up to ``timeout_s`` [s]."""
        deadline = time.monotonic() + timeout_s
        msr: FriMsr | None = None
        addr: tuple = ()
        while msr is None:
            remaining = deadline - time.monotonic()
            got = self._recv(max(remaining, 0.0))
            if got is None:
                return None
            msr = self._accept(*got)
            addr = got[1]
        dq = self._ingest(msr)
        while True:  # drain: answer only the newest queued MSR
            got = self._recv(0.0)
            if got is None:
                break
            newer = self._accept(*got)
            if newer is not None:
                self._stats["skipped"] += 1
                msr, addr = newer, got[1]
                dq = self._ingest(msr)
        self._stats["gaps"] = self.velocity.gaps
        self._last = msr
        self._last_addr = (str(addr[0]), int(addr[1]))
        self._answered = False
        return self._state(msr, dq)

    def _state(self, msr: FriMsr, dq: np.ndarray) -> JointState:
        t_ns = round(msr.timestamp * 1e9)
        if self._t_ns is not None and t_ns <= self._t_ns:
            t_ns = self._t_ns + 1
            self._stats["nonmonotone"] += 1
        self._t_ns = t_ns
        # decode_msr has checked what JointState's constructor would (finite, read-only (7,)
        # float64 arrays; dq from them is too)
        return trusted(
            JointState,
            seq=msr.send_seq,
            t_ns=t_ns,
            q=msr.msr_jnt_pos,
            dq=dq,
            tau_msr=msr.msr_jnt_trq,
            tau_ext=msr.est_ext_jnt_trq,
            state=SESSION_STATES[msr.state],
            quality=QUALITIES[msr.quality],
        )

    # --- CMD out ---------------------------------------------------------------------------

    @property
    def last_msr(self) -> FriMsr | None:
        """The last MSR returned by ``read``."""
        return self._last

    def write(self, command: TorqueCommand) -> None:
        """Answer the last MSR with ``command`` (see the module docstring)."""
        msr, addr, sock = self._last, self._last_addr, self._sock
        if sock is None:
            raise EndpointError("fri: write on a closed endpoint")
        if msr is None or addr is None:
            log.debug("fri: no MSR to answer yet; command %d dropped", command.seq)
            return
        if self._answered:
            self._stats["duplicate_writes"] += 1
            return
        if msr.state == FRI_STATE_CMD and command.mode == CommandMode.TORQUE:
            cmd = torque_cmd(msr, command.tau - msr.gravity, self._send_seq)
        else:
            cmd = mirror_cmd(msr, self._send_seq)
        try:
            sock.sendto(encode_cmd(cmd), addr)
        except OSError as e:
            raise EndpointError(f"fri: sending the CMD to {addr[0]}:{addr[1]} failed: {e}") from e
        self._answered = True
        self._send_seq = (self._send_seq + 1) & 0xFFFF
        self._stats["commands"] += 1

    @property
    def stats(self) -> dict[str, int]:
        return dict(self._stats)
