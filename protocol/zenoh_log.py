"""What zenoh refuses, counted in the process that refused it: refused TLS links and messages the
access control denied.

Zenoh reports neither through its Python API: a handshake that fails never becomes a link, and a
denied message never reaches a callback. It does log both (Rust ``tracing``, which zenoh-python
writes to file descriptor 1): a refused handshake as a WARN line of ``zenoh_link_tls`` (``peer
sent no certificates``, ``received fatal alert: UnknownCA``, ``invalid peer certificate``, a
plain TCP peer's ``corrupt message``), a denial as a TRACE line of the access-control
interceptor (``Using cached result: <zid> is unauthorized to Put (ingress) on eava/lwr/command``,
one per message; the uncached lines, which name the peer's certificate, are written when a new
link's permissions are computed for every message kind, not per message). ``ZenohLog.start``
turns that log on (``FILTER``; a ``RUST_LOG`` of the user's is kept, ours appended), moves fd 1
onto a pipe that a thread reads (``sys.stdout`` goes on writing to the real stdout), counts the
lines, and logs to stderr each refused handshake and the first denial per
(message, key expression, remote). Ingress denials only (messages received); what this process
would have sent and was denied is not counted.

Cost: the interceptor writes one TRACE line for every message checked, allowed ones too (two per
cycle for the robot server: the state out, the command in); the reader wakes at most every
``BATCH_S``.
"""

from __future__ import annotations

import fcntl
import os
import re
import sys
import termios
import threading
import time
from collections import Counter
from typing import Any, TextIO

ACL_TARGET = "zenoh::net::routing::interceptor::access_control"
FILTER = f"warn,{ACL_TARGET}=trace"
BATCH_S = 0.05  # the reader's longest sleep between reads [s]
PIPE_BYTES = 1 << 20  # pipe capacity asked for (Linux F_SETPIPE_SZ), so zenoh never blocks
_F_SETPIPE_SZ = 1031
_ANSI = re.compile(rb"\x1b\[[0-9;]*m")
_DENIED = re.compile(rb"(Using cached result: )?([0-9a-f]+)(?: on (\S+))? is unauthorized to "
                     rb"(.+?) \((ingress|egress)\) on (\S+)")
_CN = re.compile(rb"CertCommonName\(([^)]*)\)")
_HINT = " Hint: increase the system open file limit."  # zenoh's, on any refused accept
_LEVEL = re.compile(rb"^\S+\s+(TRACE|DEBUG|INFO|WARN|ERROR)\s")

_started: ZenohLog | None = None


class ZenohLog:
    """The counts (``counts()``): refused_links (TLS handshakes refused on this process's
    listeners or links, each retry counted), denied (access-control denials of received
    messages, per ``"<message> <key expression>"``), denied_total, and by_peer (denials per
    remote certificate common name, where the log names it). echo: where the lines go."""

    def __init__(self, echo: TextIO | None = None, prefix: str = "zenoh") -> None:
        self.echo = echo if echo is not None else sys.stderr
        self.prefix = prefix
        self._lock = threading.Lock()
        self._refused = 0
        self._denied: Counter[str] = Counter()
        self._by_peer: Counter[str] = Counter()
        self._cn: dict[bytes, str] = {}  # zid -> common name, from uncached lines
        self._logged: set[tuple[bytes, ...]] = set()
        self._fd = -1
        self._stdout = -1
        self._wake = threading.Event()  # cuts the reader's batching sleep short
        self._in_read = False  # the reader waits in os.read (it has fed all it read)
        self._reads = 0

    # --- start -------------------------------------------------------------------------------

    def start(self) -> ZenohLog:
        """Capture zenoh's log in this process (once per process: zenoh's logger is global; a
        second call returns the first tap)."""
        global _started
        if _started is not None:
            return _started
        import zenoh

        sys.stdout.flush()
        self._stdout = os.dup(1)
        r, w = os.pipe()
        try:
            fcntl.fcntl(w, _F_SETPIPE_SZ, PIPE_BYTES)
        except OSError:
            pass  # the default 64 kB
        os.dup2(w, 1)
        os.close(w)
        sys.stdout = os.fdopen(self._stdout, "w", buffering=1, closefd=False)
        self._fd = r
        threading.Thread(target=self._read, name="zenoh-log", daemon=True).start()
        os.environ.setdefault("NO_COLOR", "1")  # plain lines: less to write and to strip
        user = os.environ.get("RUST_LOG")
        if user:
            os.environ["RUST_LOG"] = f"{user},{FILTER}"
        zenoh.init_log_from_env_or(FILTER)
        _started = self
        return self

    # --- the reader ------------------------------------------------------------------------------

    def _read(self) -> None:
        pending = b""
        while True:
            self._in_read = True
            try:
                chunk = os.read(self._fd, 1 << 16)
            except OSError:
                return
            finally:
                self._reads += 1
                self._in_read = False
            if not chunk:
                return
            *lines, pending = (pending + chunk).split(b"\n")
            for line in lines:
                self.feed(line)
            self._wake.wait(BATCH_S if len(chunk) < (1 << 15) else 0)
            self._wake.clear()

    def _settle(self, timeout_s: float = 1.0) -> None:
        """Let the reader take in what zenoh has written so far (so counts are complete): done
        when the pipe is empty and the reader waits in ``read`` with nothing new read."""
        if self._fd < 0:
            return
        end = time.monotonic() + timeout_s
        buf = bytearray(4)
        while time.monotonic() < end:
            self._wake.set()
            reads = self._reads
            fcntl.ioctl(self._fd, termios.FIONREAD, buf)
            if int.from_bytes(buf, sys.byteorder) == 0 and self._in_read:
                time.sleep(0.002)
                if self._in_read and self._reads == reads:
                    return
            time.sleep(0.001)

    def feed(self, raw: bytes) -> None:
        """Count one line of zenoh's log (public for tests)."""
        if b" is authorized to " in raw:  # the interceptor's line for every allowed message
            return
        line = _ANSI.sub(b"", raw).rstrip()
        if not line:
            return
        level = _LEVEL.match(line)
        if level is None:  # not a log line: something else wrote to stdout; pass it on
            os.write(self._stdout if self._stdout >= 0 else 1, raw + b"\n")
            return
        lvl = level.group(1)
        m = _DENIED.search(line) if lvl == b"TRACE" else None
        if m is not None:
            self._denial(m, line)
            return
        if lvl in (b"WARN", b"ERROR"):
            refused = b"zenoh_link_tls" in line
            with self._lock:
                self._refused += refused
            what = "refused a TLS link: " if refused else ""
            self._log(f"{what}{self._message(line)}")

    def _denial(self, m: re.Match[bytes], line: bytes) -> None:
        cached, zid, face, message, flow, key = m.groups()
        cn = _CN.search(face or b"")
        with self._lock:
            if cn is not None:
                self._cn[zid] = cn.group(1).decode(errors="replace")
            peer = self._cn.get(zid, zid.decode()[:8])
            if flow != b"ingress" or cached is None:  # uncached: the cache being filled
                return
            label = f"{message.decode(errors='replace')} {key.decode(errors='replace')}"
            self._denied[label] += 1
            self._by_peer[peer] += 1
            first = (zid, message, flow, key) not in self._logged
            self._logged.add((zid, message, flow, key))
        if first:
            self._log(f"access control denied {label} from {peer} (further ones only counted)")

    @staticmethod
    def _message(line: bytes) -> str:
        text = line.decode(errors="replace").replace(_HINT, "")
        _, sep, rest = text.partition(": ")
        return rest if sep else text

    def _log(self, text: str) -> None:
        try:
            print(f"{self.prefix}: {text}", file=self.echo, flush=True)
        except (OSError, ValueError):
            pass

    # --- what was counted ------------------------------------------------------------------------

    def counts(self) -> dict[str, Any]:
        """refused_links, denied_total, denied (per message and key), by_peer: all that zenoh
        had written when called."""
        self._settle()
        with self._lock:
            return {"refused_links": self._refused, "denied_total": sum(self._denied.values()),
                    "denied": dict(self._denied), "by_peer": dict(self._by_peer)}
