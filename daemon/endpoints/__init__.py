"""Robot endpoints: one small interface (``base.Endpoint``), swappable by URL (``url``).

- ``base``: the ``Endpoint`` protocol (what the loop needs of a robot) and ``InprocRobot``;
- ``url``: ``parse_url`` and ``open_endpoint`` (``zenoh://``, ``fri://``);
- ``inproc``: ``InprocEndpoint``, a robot object in the same process;
- ``zenoh``: ``ZenohEndpoint``, the robot server over Zenoh;
- ``fri``: ``FriEndpoint``, the KUKA box over FRI 1.x (UDP), with ``fri_velocity``, the joint
  velocity estimated from its positions.

``zenoh`` and ``fri`` are imported on use (``open_endpoint`` does), not here.
"""

from daemon.endpoints.base import Endpoint, InprocRobot
from daemon.endpoints.inproc import InprocEndpoint
from daemon.endpoints.url import EndpointUrl, is_loopback, open_endpoint, parse_url, split_host_port

__all__ = [
    "Endpoint",
    "EndpointUrl",
    "InprocEndpoint",
    "InprocRobot",
    "is_loopback",
    "open_endpoint",
    "parse_url",
    "split_host_port",
]
