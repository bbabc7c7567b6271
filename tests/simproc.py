"""``python -m sim_server.main`` in a subprocess for the server tests; stderr collected by a
thread, the ``eava sim: ready {json}`` line awaited on condition, the exit summary parsed."""

from __future__ import annotations

import json
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
TIMEOUT = 10.0
READY = "eava sim: ready "


class SimProcess:
    """The robot server with ``args``."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sim_server.main", *args],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.stderr: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.stderr.append(line)
            self.lines.put(line)

    def wait_ready(self) -> dict[str, Any]:
        """The server's ready record, once it has printed it."""
        end = time.monotonic() + TIMEOUT
        while time.monotonic() < end:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                assert self.proc.poll() is None, "".join(self.stderr)
                continue
            if line.startswith(READY):
                return json.loads(line.removeprefix(READY))
        raise AssertionError("server not ready: " + "".join(self.stderr))

    def summary(self, timeout: float = TIMEOUT) -> dict[str, Any]:
        """The exit summary (last stdout line) after the server ends with code 0."""
        out, _ = self.proc.communicate(timeout=timeout)
        assert self.proc.returncode == 0, "".join(self.stderr)
        return json.loads(out.strip().splitlines()[-1])

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
