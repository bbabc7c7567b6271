"""Zenoh key expressions and session configuration, built in one place.

Keys: ``eava/<robot>/state`` (JointState), ``eava/<robot>/command`` (TorqueCommand),
``eava/<robot>/status``, ``eava/<robot>/truth`` (ground truth for evaluation; the controller never
reads it) and ``eava/<robot>/alive/<role>`` (liveliness tokens). Ids are lowercase
``[a-z0-9_-]+``. ``eava/floor/ping`` and ``eava/floor/pong``: the bare echo of ``eava bench``
(``experiments.echo``), no robot.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence

import zenoh

PREFIX = "eava"
DEFAULT_ROBOT = "lwr"
SERVER_ENDPOINT = "tcp/127.0.0.1:7447"  # where the robot server listens by default
MODES = ("peer", "client", "router")
FLOOR_LEGS = ("ping", "pong")  # bench -> echo, echo -> bench

_ID = re.compile(r"[a-z0-9_-]+")


def _check_id(kind: str, value: object) -> str:
    if not isinstance(value, str) or _ID.fullmatch(value) is None:
        raise ValueError(f"{kind} {value!r}: expected lowercase letters, digits, '_' or '-'")
    return value


def state_key(robot: str = DEFAULT_ROBOT) -> str:
    """Key of the robot's JointState stream."""
    return f"{PREFIX}/{_check_id('robot id', robot)}/state"


def command_key(robot: str = DEFAULT_ROBOT) -> str:
    """Key of the controller's TorqueCommand stream."""
    return f"{PREFIX}/{_check_id('robot id', robot)}/command"


def status_key(robot: str = DEFAULT_ROBOT) -> str:
    """Key of status messages (session state, counters)."""
    return f"{PREFIX}/{_check_id('robot id', robot)}/status"


def truth_key(robot: str = DEFAULT_ROBOT) -> str:
    """Key of simulator ground truth (true parameters, external torque); evaluation only."""
    return f"{PREFIX}/{_check_id('robot id', robot)}/truth"


def liveliness_key(robot: str = DEFAULT_ROBOT, role: str = "server") -> str:
    """Key of a process's liveliness token, e.g. ``eava/lwr/alive/server``."""
    return f"{PREFIX}/{_check_id('robot id', robot)}/alive/{_check_id('role', role)}"


def floor_key(leg: str) -> str:
    """Key of one leg of the bare-echo benchmark: ``ping`` (to the echo) or ``pong`` (back)."""
    if leg not in FLOOR_LEGS:
        raise ValueError(f"floor leg {leg!r}: expected one of {', '.join(FLOOR_LEGS)}")
    return f"{PREFIX}/floor/{leg}"


def _endpoints(kind: str, value: str | Sequence[str] | None) -> list[str]:
    if value is None:
        return []
    items = [value] if isinstance(value, str) else list(value)
    for e in items:
        if not isinstance(e, str) or "/" not in e:
            raise ValueError(f"zenoh_config.{kind}: {e!r} is not an endpoint like 'tcp/host:port'")
    return items


def zenoh_config(
    mode: str = "peer",
    listen: str | Sequence[str] | None = None,
    connect: str | Sequence[str] | None = None,
) -> zenoh.Config:
    """The zenoh.Config for one process: multicast scouting off, endpoints explicit.

    listen, connect: endpoint(s) such as ``SERVER_ENDPOINT``; None means none (so a process
    never listens on zenoh's default all-interfaces port unless asked). ValueError for an
    unknown mode, a client asked to listen, or an endpoint zenoh rejects.
    """
    if mode not in MODES:
        raise ValueError(f"zenoh_config.mode: {mode!r}, expected one of {', '.join(MODES)}")
    listen_eps = _endpoints("listen", listen)
    connect_eps = _endpoints("connect", connect)
    if mode == "client" and listen_eps:
        raise ValueError("zenoh_config.listen: a client does not listen; use mode='peer'")
    config = zenoh.Config()
    try:
        config.insert_json5("mode", json.dumps(mode))
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5("listen/endpoints", json.dumps(listen_eps))
        config.insert_json5("connect/endpoints", json.dumps(connect_eps))
    except zenoh.ZError as e:
        raise ValueError(f"zenoh_config: {e}") from e
    return config
