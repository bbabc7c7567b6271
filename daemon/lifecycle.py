"""The daemon's lifecycle and its flight recorder.

States: unconfigured → inactive (state read, zero torque) → active (commands flow) → finalized.
Transitions::

    configure   unconfigured → inactive
    activate    inactive     → active
    deactivate  active       → inactive
    finalize    unconfigured | inactive → finalized   (deactivate first when active)
    error       any state    → finalized               (from finalized: stays finalized)

Any other transition raises LifecycleError naming from and to.
"""

from __future__ import annotations

from collections import deque
from enum import Enum
from pathlib import Path

import numpy as np

from daemon.errors import ConfigError, LifecycleError
from protocol.robot import N_JOINTS


class LifecycleState(Enum):
    """Where the daemon is in its lifecycle."""

    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"  # state is read, zero torque is commanded
    ACTIVE = "active"  # the controller's commands flow
    FINALIZED = "finalized"


_S = LifecycleState
TRANSITIONS: dict[str, tuple[frozenset[LifecycleState], LifecycleState]] = {
    "configure": (frozenset({_S.UNCONFIGURED}), _S.INACTIVE),
    "activate": (frozenset({_S.INACTIVE}), _S.ACTIVE),
    "deactivate": (frozenset({_S.ACTIVE}), _S.INACTIVE),
    "finalize": (frozenset({_S.UNCONFIGURED, _S.INACTIVE}), _S.FINALIZED),
    "error": (frozenset(_S), _S.FINALIZED),
}


class Lifecycle:
    """The state machine. ``state`` changes only through the transition methods."""

    def __init__(self) -> None:
        self._state = LifecycleState.UNCONFIGURED

    @property
    def state(self) -> LifecycleState:
        return self._state

    @property
    def active(self) -> bool:
        """Commands flow."""
        return self._state is LifecycleState.ACTIVE

    def allowed(self, transition: str) -> bool:
        """Whether ``transition`` is allowed from the current state."""
        sources, _ = TRANSITIONS[transition]
        return self._state in sources

    def transition(self, transition: str) -> LifecycleState:
        """Take ``transition`` (a key of TRANSITIONS); return the new state."""
        if transition not in TRANSITIONS:
            raise ValueError(f"unknown lifecycle transition {transition!r}")
        sources, target = TRANSITIONS[transition]
        if self._state not in sources:
            raise LifecycleError(self._state.value, target.value, transition)
        self._state = target
        return target

    def configure(self) -> LifecycleState:
        return self.transition("configure")

    def activate(self) -> LifecycleState:
        return self.transition("activate")

    def deactivate(self) -> LifecycleState:
        return self.transition("deactivate")

    def finalize(self) -> LifecycleState:
        return self.transition("finalize")

    def error(self) -> LifecycleState:
        """Go to finalized from any state (never raises)."""
        return self.transition("error")


class FlightRecorder:
    """Ring buffer of the last ``n`` (state, command) records (any objects, None allowed)."""

    def __init__(self, n: int) -> None:
        if isinstance(n, bool) or not isinstance(n, int) or n <= 0:
            raise ConfigError("n", f"must be an integer > 0, got {n!r}")
        self.n = n
        self._buf: deque[tuple[object, object]] = deque(maxlen=n)

    def __len__(self) -> int:
        return len(self._buf)

    def record(self, state: object, command: object) -> None:
        """Append one record, dropping the oldest when full."""
        self._buf.append((state, command))

    def records(self) -> list[tuple[object, object]]:
        """The records held, oldest first."""
        return list(self._buf)

    def clear(self) -> None:
        self._buf.clear()

    def dump(self, path: str | Path) -> Path:
        """Write the records to ``path`` as npz (exactly that name); return the path.

        Arrays, one row per record, oldest first: state_valid (bool), state_seq, state_t_ns
        (int64), state_q [rad], state_dq [rad/s] (k, 7); command_valid (bool), command_seq
        (int64), command_tau [Nm] (k, 7). A record whose state (command) lacks those attributes
        has valid False, NaN vectors and -1 integers.
        """
        recs = self.records()
        states = [s for s, _ in recs]
        commands = [c for _, c in recs]
        arrays: dict[str, np.ndarray] = {}
        arrays.update(_columns("state", states, ints=("seq", "t_ns"), vectors=("q", "dq")))
        arrays.update(_columns("command", commands, ints=("seq",), vectors=("tau",)))
        path = Path(path)
        with path.open("wb") as f:
            np.savez(f, **arrays)  # type: ignore[arg-type]
        return path


def _columns(
    prefix: str, objs: list[object], ints: tuple[str, ...], vectors: tuple[str, ...]
) -> dict[str, np.ndarray]:
    """Stack the named attributes of ``objs`` into arrays ``<prefix>_<name>``."""
    names = ints + vectors
    valid = np.array([all(hasattr(o, a) for a in names) for o in objs], dtype=bool)
    k = len(objs)
    out: dict[str, np.ndarray] = {f"{prefix}_valid": valid}
    for a in ints:
        col = np.full(k, -1, dtype=np.int64)
        for i, o in enumerate(objs):
            if valid[i]:
                col[i] = int(getattr(o, a))
        out[f"{prefix}_{a}"] = col
    for a in vectors:
        vec = np.full((k, N_JOINTS), np.nan)
        for i, o in enumerate(objs):
            if valid[i]:
                vec[i] = np.asarray(getattr(o, a), dtype=np.float64)
        out[f"{prefix}_{a}"] = vec
    return out


def load_flight_record(path: str | Path) -> dict[str, np.ndarray]:
    """Read a file written by ``FlightRecorder.dump`` into a dict of arrays."""
    with np.load(Path(path)) as data:
        return {k: data[k] for k in data.files}
