"""Per-tick trace of the controller side, preallocated (the trace.npz contract of README)."""

from __future__ import annotations

import numpy as np

from daemon.control.controller import Diagnostics
from daemon.control.model import N_PARAMS
from protocol.robot import N_JOINTS

VEC_FIELDS = ("q", "dq", "q_d", "dq_d", "s", "tau", "E", "E_star", "sigma", "y_tilde", "tau_ext",
              "tau_cmd")
SCALAR_FIELDS = ("psi", "psi_star", "dDM", "safety_flags")


class TraceRecorder:
    """One row per control tick; ``arrays()`` returns the trimmed trace dict."""

    def __init__(self, capacity: int) -> None:
        self.n = 0
        self.capacity = capacity
        self.t = np.zeros(capacity)
        self.vec = {k: np.zeros((capacity, N_JOINTS)) for k in VEC_FIELDS}
        self.scalar = {k: np.zeros(capacity) for k in SCALAR_FIELDS}
        self.pi_hat = np.zeros((capacity, N_PARAMS))
        self._open = False  # the last record() took a row that record_command may complete

    def record(self, t: float, q: np.ndarray, dq: np.ndarray, d: Diagnostics,
               tau_ext: np.ndarray) -> None:
        """Append one tick (silently ignored once full)."""
        k = self.n
        self._open = k < self.capacity
        if not self._open:
            return
        self.t[k] = t
        v = self.vec
        v["q"][k] = q
        v["dq"][k] = dq
        v["q_d"][k] = d.q_d
        v["dq_d"][k] = d.dq_d
        v["s"][k] = d.s
        v["tau"][k] = d.tau
        v["E"][k] = d.E
        v["E_star"][k] = d.E_star
        v["sigma"][k] = d.sigma
        v["y_tilde"][k] = d.y_tilde
        v["tau_ext"][k] = tau_ext
        self.scalar["psi"][k] = d.psi
        self.scalar["psi_star"][k] = d.psi_star
        self.scalar["dDM"][k] = d.dDM
        self.pi_hat[k] = d.pi_hat
        v["tau_cmd"][k] = np.nan  # until record_command: no command left this tick (a stop)
        self.scalar["safety_flags"][k] = 0.0
        self.n = k + 1

    def record_command(self, tau_cmd: np.ndarray, safety_flags: int) -> None:
        """The command the last recorded tick sent (or, in shadow mode, would have sent) after
        the safety chain [Nm], and the chain's flags."""
        if self._open:
            k = self.n - 1
            self.vec["tau_cmd"][k] = tau_cmd
            self.scalar["safety_flags"][k] = safety_flags
            self._open = False

    def arrays(
        self, pi_true: np.ndarray | None = None, gamma: float = 0.0
    ) -> dict[str, np.ndarray]:
        """The trace dict; pi_true (70,) and gamma are the run's constants."""
        n = self.n
        out: dict[str, np.ndarray] = {"t": self.t[:n].copy()}
        out.update({k: a[:n].copy() for k, a in self.vec.items()})
        out.update({k: a[:n].copy() for k, a in self.scalar.items()})
        out["pi_hat"] = self.pi_hat[:n].copy()
        out["pi_true"] = (
            np.full(N_PARAMS, np.nan) if pi_true is None else np.asarray(pi_true, float).copy()
        )
        out["gamma"] = np.asarray(float(gamma))
        return out
