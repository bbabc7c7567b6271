"""Per-tick trace of the controller side, preallocated: the TRACE fields of
``daemon.diagnostics`` (the trace.npz contract of README)."""

from __future__ import annotations

import numpy as np

from daemon.diagnostics import CONTROLLER, FIELDS, RUN, TRACE, Diagnostics, carried_by

_PER_TICK = tuple(f for f in carried_by(TRACE) if f.source != RUN)
_FROM_DIAG = tuple(f.name for f in _PER_TICK if f.source == CONTROLLER and f.name != "t")


class TraceRecorder:
    """One row per control tick; ``arrays()`` returns the trimmed trace dict."""

    def __init__(self, capacity: int) -> None:
        self.n = 0
        self.capacity = capacity
        #: field name -> (capacity, *shape) rows
        self.columns = {f.name: np.zeros((capacity, *f.dims)) for f in _PER_TICK}
        self._from_diag = [(name, self.columns[name]) for name in _FROM_DIAG]
        self._open = False  # the last record() took a row that record_command may complete

    def record(self, t: float, q: np.ndarray, dq: np.ndarray, d: Diagnostics,
               tau_ext: np.ndarray) -> None:
        """Append one tick (silently ignored once full)."""
        k = self.n
        self._open = k < self.capacity
        if not self._open:
            return
        c = self.columns
        c["t"][k] = t
        c["q"][k] = q
        c["dq"][k] = dq
        c["tau_ext"][k] = tau_ext
        for name, column in self._from_diag:
            column[k] = getattr(d, name)
        c["tau_cmd"][k] = np.nan  # until record_command: no command left this tick (a stop)
        c["safety_flags"][k] = 0.0
        self.n = k + 1

    def record_command(self, tau_cmd: np.ndarray, safety_flags: int) -> None:
        """The command the last recorded tick sent (or, in shadow mode, would have sent) after
        the safety chain [Nm], and the chain's flags."""
        if self._open:
            k = self.n - 1
            self.columns["tau_cmd"][k] = tau_cmd
            self.columns["safety_flags"][k] = safety_flags
            self._open = False

    def arrays(
        self, pi_true: np.ndarray | None = None, gamma: float = 0.0
    ) -> dict[str, np.ndarray]:
        """The trace dict; pi_true (70,) and gamma are the run's constants."""
        n = self.n
        out = {name: column[:n].copy() for name, column in self.columns.items()}
        out["pi_true"] = (
            np.full(FIELDS["pi_true"].dims, np.nan) if pi_true is None
            else np.asarray(pi_true, float).copy()
        )
        out["gamma"] = np.asarray(float(gamma))
        return out
