"""Seeded loopback impairment relays for the fault tests: UDP (FRI) and TCP (Zenoh).

- ``UdpRelay``: sits between the FRI box and the daemon. The box sends its MSRs to
  ``relay.box_side`` (give it as the box's ``--remote``); the relay forwards them from its own
  daemon-side socket to the daemon's port, and the daemon's answers back to the box from
  ``box_side``, so the box sees its configured remote answering. Each datagram, per direction,
  may be dropped, corrupted (bytes flipped), duplicated, delayed or held back and sent after the
  next one (reordered), each with its own probability, drawn from a seeded numpy Generator.
- ``TcpProxy``: listens on 127.0.0.1 and opens one upstream connection per accepted client
  (the daemon's Zenoh session to the sim's listen port). Each chunk read may be delayed (a
  stall of the stream: TCP has no loss to emulate); ``kill()`` closes every connection (a link
  cut), after which new connections are accepted again.

``counts`` says what was done. Everything binds and connects to 127.0.0.1 only.
"""

from __future__ import annotations

import heapq
import itertools
import select
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

HOST = "127.0.0.1"
MSR_SIZE = 916  # FRI 1.x measurement datagram [bytes]
Address = tuple[str, int]


@dataclass(frozen=True)
class Impairment:
    """Per-datagram probabilities, and the delay range [s] of a delayed one."""

    drop: float = 0.0
    truncate: float = 0.0  # cut to a random shorter length (always undecodable)
    corrupt: float = 0.0
    duplicate: float = 0.0
    delay: float = 0.0
    reorder: float = 0.0
    delay_s: tuple[float, float] = (0.001, 0.005)
    corrupt_bytes: int = 4


class UdpRelay:
    """UDP relay box <-> daemon (module docstring). daemon: the daemon's (host, port); to_daemon,
    to_box: impairments per direction; seed: the Generator's seed."""

    def __init__(self, daemon: Address, to_daemon: Impairment = Impairment(),
                 to_box: Impairment = Impairment(), seed: int = 0) -> None:
        self.daemon = daemon
        self.imp = {"to_daemon": to_daemon, "to_box": to_box}
        # a datagram rewriter per direction (applied before the impairments), e.g. a fake box bug
        self.rewrite: dict[str, Callable[[bytes], bytes] | None] = {
            "to_daemon": None, "to_box": None}
        self.rng = np.random.default_rng(seed)
        self.counts = {k: 0 for k in ("received", "forwarded", "dropped", "truncated", "corrupted",
                                      "duplicated", "delayed", "reordered")}
        self._a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the box talks to this
        self._a.bind((HOST, 0))
        self._b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # this talks to the daemon
        self._b.bind((HOST, 0))
        self.box: Address | None = None
        self.cmd_run = 0  # consecutive MSRs from the box in CMD
        self._queue: list[tuple[float, int, socket.socket, Address, bytes]] = []
        self._held: dict[str, tuple[socket.socket, Address, bytes] | None] = {
            "to_daemon": None, "to_box": None}
        self._order = itertools.count()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="udp-relay", daemon=True)

    @property
    def box_side(self) -> Address:
        """Where the box sends (its ``--remote``)."""
        return self._a.getsockname()[:2]

    def start(self) -> UdpRelay:
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._a.close()
        self._b.close()

    def __enter__(self) -> UdpRelay:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counts)

    def _count(self, key: str) -> None:
        with self._lock:
            self.counts[key] += 1

    def _watch(self, data: bytes) -> None:
        """Track the FRI session state of the box's MSRs (uint16 at byte 144 of 916)."""
        if len(data) == MSR_SIZE:
            cmd = data[144:146] == b"\x02\x00"
            with self._lock:
                self.cmd_run = self.cmd_run + 1 if cmd else 0

    def _impair(self, direction: str, sock: socket.socket, to: Address, data: bytes) -> None:
        imp, rng = self.imp[direction], self.rng
        self._count("received")
        rewrite = self.rewrite[direction]
        if rewrite is not None:
            data = rewrite(data)
        if rng.random() < imp.drop:
            self._count("dropped")
            return
        if len(data) > 1 and rng.random() < imp.truncate:
            data = data[: int(rng.integers(0, len(data)))]
            self._count("truncated")
        if rng.random() < imp.corrupt:
            buf = bytearray(data)
            for i in rng.integers(0, len(buf), size=min(imp.corrupt_bytes, len(buf))):
                buf[i] ^= int(rng.integers(1, 256))
            data = bytes(buf)
            self._count("corrupted")
        copies = 2 if rng.random() < imp.duplicate else 1
        if copies == 2:
            self._count("duplicated")
        now = time.monotonic()
        at = now
        if rng.random() < imp.delay:
            at = now + float(rng.uniform(*imp.delay_s))
            self._count("delayed")
        held = self._held[direction]
        if held is None and rng.random() < imp.reorder:
            self._held[direction] = (sock, to, data)  # sent after the next datagram
            self._count("reordered")
            return
        for _ in range(copies):
            heapq.heappush(self._queue, (at, next(self._order), sock, to, data))
        if held is not None:
            self._held[direction] = None
            heapq.heappush(self._queue, (at, next(self._order), *held))

    def _flush(self) -> float:
        """Send what is due; the time to the next scheduled send [s] (0.05 when idle)."""
        now = time.monotonic()
        while self._queue and self._queue[0][0] <= now:
            _, _, sock, to, data = heapq.heappop(self._queue)
            try:
                sock.sendto(data, to)
                self._count("forwarded")
            except OSError:
                pass
        return max(0.0, self._queue[0][0] - now) if self._queue else 0.05

    def _run(self) -> None:
        while not self._stop.is_set():
            wait = self._flush()
            try:
                ready, _, _ = select.select([self._a, self._b], [], [], wait)
            except (OSError, ValueError):
                return
            for sock in ready:
                try:
                    data, addr = sock.recvfrom(4096)
                except OSError:
                    continue
                if sock is self._a:
                    self.box = (str(addr[0]), int(addr[1]))
                    self._watch(data)
                    self._impair("to_daemon", self._b, self.daemon, data)
                elif self.box is not None:
                    self._impair("to_box", self._a, self.box, data)


class TcpProxy:
    """TCP proxy 127.0.0.1:port -> upstream (module docstring). stall: probability that a chunk
    is delayed by a uniform draw from stall_s [s] before it is forwarded; seed: the Generator's
    seed."""

    def __init__(self, upstream: Address, stall: float = 0.0,
                 stall_s: tuple[float, float] = (0.001, 0.01), seed: int = 0) -> None:
        self.upstream = upstream
        self.stall = stall
        self.stall_s = stall_s
        self.rng = np.random.default_rng(seed)
        self.counts = {"connections": 0, "chunks": 0, "bytes": 0, "stalled": 0, "killed": 0}
        self._lock = threading.Lock()
        self._listen = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listen.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._listen.bind((HOST, 0))
        self._listen.listen(8)
        self._conns: list[socket.socket] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._accept, name="tcp-proxy", daemon=True)

    @property
    def port(self) -> int:
        return int(self._listen.getsockname()[1])

    def start(self) -> TcpProxy:
        self._thread.start()
        return self

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counts)

    def kill(self) -> None:
        """Cut every open connection (both ends see a reset or EOF)."""
        with self._lock:
            conns, self._conns = self._conns, []
            self.counts["killed"] += len(conns)
        for c in conns:
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            c.close()

    def close(self) -> None:
        self._stop.set()
        self._listen.close()
        self.kill()
        self._thread.join(timeout=5.0)

    def __enter__(self) -> TcpProxy:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                client, _ = self._listen.accept()
            except OSError:
                return
            try:
                up = socket.create_connection(self.upstream, timeout=5.0)
            except OSError:
                client.close()
                continue
            up.settimeout(None)
            for s in (client, up):
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._conns += [client, up]
                self.counts["connections"] += 1
            for src, dst in ((client, up), (up, client)):
                threading.Thread(target=self._pump, args=(src, dst), daemon=True).start()

    def _pump(self, src: socket.socket, dst: socket.socket) -> None:
        while True:
            try:
                data = src.recv(65536)
            except OSError:
                data = b""
            if not data:
                break
            with self._lock:
                self.counts["chunks"] += 1
                self.counts["bytes"] += len(data)
                stall = self.rng.random() < self.stall
                wait = float(self.rng.uniform(*self.stall_s)) if stall else 0.0
                if stall:
                    self.counts["stalled"] += 1
            if wait:
                self._stop.wait(wait)  # the stream stalls: order is kept, as TCP keeps it
            try:
                dst.sendall(data)
            except OSError:
                break
        for s in (src, dst):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
