"""Messages robot and controller exchange each cycle. Frozen; arrays checked and read-only.

Time on the wire is integer nanoseconds. Joints in order A1, A2, E1, A3, A4, A5, A6.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from enum import IntEnum
from typing import Any, TypeVar

import numpy as np

from protocol.checks import all_finite
from protocol.robot import N_JOINTS

MESSAGE_VERSION = 1


class SessionState(IntEnum):
    """Robot-side session state, mirroring FRI 1.x (OFF, MON, CMD)."""

    OFF = 0
    MON = 1  # monitor: commands are ignored
    CMD = 2  # commanding


class Quality(IntEnum):
    """Link quality, mirroring FRI 1.x."""

    INVALID = -1
    UNACCEPTABLE = 0
    BAD = 1
    OK = 2
    PERFECT = 3


class CommandMode(IntEnum):
    """What a TorqueCommand asks of the robot."""

    HOLD = 0  # robot side holds (gravity compensation + damping); tau ignored
    TORQUE = 1  # apply tau (controller's full torque, gravity included)


_E = TypeVar("_E", bound=IntEnum)
_M = TypeVar("_M")
_F8 = np.dtype(np.float64)
# int value -> member, for decoders and the constructors' checks
SESSION_STATES: Mapping[int, SessionState] = {m.value: m for m in SessionState}
QUALITIES: Mapping[int, Quality] = {m.value: m for m in Quality}
COMMAND_MODES: Mapping[int, CommandMode] = {m.value: m for m in CommandMode}


def joint_vector(name: str, value: object) -> np.ndarray:
    """A finite (7,) float64 read-only copy of ``value``; ValueError naming ``name`` otherwise."""
    if type(value) is np.ndarray and value.dtype == _F8:  # the per-tick case: one copy
        a = value.copy()
    else:
        a = np.array(value, dtype=np.float64)
    if a.shape != (N_JOINTS,):
        raise ValueError(f"{name}: shape {a.shape}, expected ({N_JOINTS},)")
    if not all_finite(a):
        raise ValueError(f"{name}: non-finite value")
    a.setflags(write=False)
    return a


def _enum(kind: type[_E], members: Mapping[int, _E], value: object) -> _E:
    """``value`` as a member of ``kind`` (a dict lookup for ints; the constructor's ValueError
    for anything else)."""
    if isinstance(value, kind):
        return value
    member = members.get(value) if type(value) is int else None
    return member if member is not None else kind(value)  # type: ignore[arg-type]


@dataclass(frozen=True)
class JointState:
    """One measurement. seq: robot's counter; t_ns: robot time [ns]; q [rad]; dq [rad/s];
    tau_msr: measured joint torque [Nm]; tau_ext: estimated external torque [Nm];
    period_ns: the robot's cycle [ns] (a KUKA box: 1..100 ms), what a controller times itself
    by (sequence count x period), never by t_ns."""

    seq: int
    t_ns: int
    q: np.ndarray
    dq: np.ndarray
    tau_msr: np.ndarray = field(default_factory=lambda: np.zeros(N_JOINTS))
    tau_ext: np.ndarray = field(default_factory=lambda: np.zeros(N_JOINTS))
    state: SessionState = SessionState.CMD
    quality: Quality = Quality.PERFECT
    period_ns: int = 1_000_000

    def __post_init__(self) -> None:
        if type(self.period_ns) is not int:
            raise ValueError(f"JointState.period_ns: expected int, got {self.period_ns!r}")
        for name in ("q", "dq", "tau_msr", "tau_ext"):
            object.__setattr__(self, name, joint_vector(f"JointState.{name}", getattr(self, name)))
        object.__setattr__(self, "state", _enum(SessionState, SESSION_STATES, self.state))
        object.__setattr__(self, "quality", _enum(Quality, QUALITIES, self.quality))

    @property
    def t(self) -> float:
        """Robot time [s]."""
        return self.t_ns * 1e-9


@dataclass(frozen=True)
class TorqueCommand:
    """One command. seq: controller's counter; state_seq: the JointState.seq it answers;
    tau: joint torque [Nm] (the full torque, gravity included); mode: CommandMode."""

    seq: int
    state_seq: int
    tau: np.ndarray
    mode: CommandMode = CommandMode.TORQUE

    def __post_init__(self) -> None:
        object.__setattr__(self, "tau", joint_vector("TorqueCommand.tau", self.tau))
        object.__setattr__(self, "mode", _enum(CommandMode, COMMAND_MODES, self.mode))


_FIELD_NAMES: dict[type, frozenset[str]] = {
    cls: frozenset(f.name for f in fields(cls)) for cls in (JointState, TorqueCommand)
}


def trusted(cls: type[_M], **values: Any) -> _M:
    """A ``cls`` (JointState or TorqueCommand) from values the caller has already checked as the
    constructor would: finite read-only float64 (7,) arrays, ints, enum members. No checks and
    no copies (the constructor's cost ~5-20 us per message in the 1 kHz loop). Every field must
    be given: TypeError naming the difference otherwise."""
    names = _FIELD_NAMES[cls]
    if values.keys() != names:
        raise TypeError(f"trusted({cls.__name__}): missing {sorted(names - values.keys())}, "
                        f"unknown {sorted(values.keys() - names)}")
    obj = object.__new__(cls)
    obj.__dict__.update(values)
    return obj
