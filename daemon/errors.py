"""The daemon's exceptions, one tree.

Per-tick problems are counted and flagged, not raised. Exceptions are for conditions that end the
loop (``LoopError`` and subclasses, carrying the last (state, command) records as a flight
record), bad configuration (``ConfigError``, a ValueError defined in ``protocol.errors`` because
the robot server raises it too, re-exported here) and illegal lifecycle transitions.
"""

from __future__ import annotations

from collections.abc import Iterable

from protocol.errors import ConfigError as ConfigError  # re-exported for the daemon's importers

FlightRecord = list[tuple[object, object]]


class EavaError(Exception):
    """Base of the daemon's loop and lifecycle exceptions (``ConfigError`` and ``EstimateError``
    are ValueErrors instead)."""


class EstimateError(ConfigError):
    """An estimate file is wrong. path: the file; field: the entry (e.g. 'links.7.pi'); reason:
    what is wrong with it."""

    def __init__(self, path: str, field: str, reason: str) -> None:
        ValueError.__init__(self, f"estimate file {path}: {field}: {reason}")
        self.path = path
        self.field = field
        self.reason = reason

    def __reduce__(self) -> tuple[type, tuple[str, str, str]]:  # type: ignore[override]
        return (type(self), (self.path, self.field, self.reason))


class LoopError(EavaError):
    """A condition that ends the control loop. flight_record: the last (state, command) records,
    oldest first."""

    def __init__(self, message: str, flight_record: Iterable[tuple[object, object]] = ()) -> None:
        super().__init__(message)
        self.message = message
        self.flight_record: FlightRecord = list(flight_record)

    def __reduce__(self) -> tuple[type, tuple[str, FlightRecord]]:
        return (type(self), (self.message, self.flight_record))


class WatchdogTimeout(LoopError):
    """No state arrived from the robot within the watchdog period."""


class EndpointError(LoopError):
    """The robot endpoint failed (closed, unreachable, protocol error)."""


class SafetyViolation(LoopError):
    """The safety chain cannot produce a command (e.g. the controller torque has a wrong shape)."""


class LifecycleError(EavaError):
    """An illegal lifecycle transition. from_state, to_state: state names; transition: the
    transition asked for (e.g. 'activate')."""

    def __init__(self, from_state: str, to_state: str, transition: str = "") -> None:
        what = f" '{transition}'" if transition else ""
        super().__init__(f"illegal lifecycle transition{what}: {from_state} -> {to_state}")
        self.from_state = from_state
        self.to_state = to_state
        self.transition = transition

    def __reduce__(self) -> tuple[type, tuple[str, str, str]]:
        return (type(self), (self.from_state, self.to_state, self.transition))
