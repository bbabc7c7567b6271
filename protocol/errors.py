"""The one configuration error, shared by the daemon and the robot server."""

from __future__ import annotations


class ConfigError(ValueError):
    """A configuration value is wrong. field: its name or dotted path (``plant.payload.mass``);
    reason: what is wrong with it."""

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"config field '{field}': {reason}")
        self.field = field
        self.reason = reason

    def __reduce__(self) -> tuple[type, tuple[str, str]]:
        return (type(self), (self.field, self.reason))
