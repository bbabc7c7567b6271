"""daemon.endpoints: URL parsing, and the Zenoh endpoint over loopback (the FRI endpoint:
tests/test_endpoints_fri.py)."""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest
import zenoh

from daemon.endpoints import open_endpoint, parse_url
from daemon.endpoints.zenoh import ZenohEndpoint
from protocol import keys, wire
from protocol.messages import CommandMode, JointState, SessionState, TorqueCommand
from protocol.robot import N_JOINTS

WAIT = 10.0  # [s] upper bound on any wait; a pass takes milliseconds


def wait_until(cond: Callable[[], bool], timeout: float = WAIT) -> bool:
    """Poll ``cond`` until it holds or ``timeout`` [s] passes."""
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# --- URLs ----------------------------------------------------------------------------------------


def test_zenoh_url_defaults_to_the_server_endpoint() -> None:
    spec = parse_url("zenoh://")
    assert (spec.kind, spec.locator) == ("zenoh", keys.SERVER_ENDPOINT)


def test_zenoh_url_with_a_locator() -> None:
    spec = parse_url("zenoh://tcp/10.0.0.5:7448")
    assert (spec.kind, spec.locator, spec.host, spec.port) == (
        "zenoh", "tcp/10.0.0.5:7448", "10.0.0.5", 7448
    )


def test_fri_url_with_host_port_and_peer() -> None:
    spec = parse_url("fri://192.168.0.2:49939?peer=192.168.0.10:49938")
    assert (spec.kind, spec.host, spec.port) == ("fri", "192.168.0.2", 49939)
    assert spec.options == {"peer": "192.168.0.10:49938"}


def test_fri_url_defaults() -> None:
    assert (parse_url("fri://").host, parse_url("fri://").port) == ("127.0.0.1", 49938)
    assert parse_url("fri://127.0.0.1").port == 49938
    assert parse_url("fri://[::1]:5000").host == "::1"


@pytest.mark.parametrize(
    ("url", "message"),
    [
        ("inproc", "needs a robot object in the same process"),
        ("tcp://127.0.0.1:1", "unknown scheme 'tcp'"),
        ("127.0.0.1:49938", "expected zenoh://"),
        ("zenoh://127.0.0.1:7447", "expected a locator like tcp/HOST:PORT"),
        ("zenoh://sctp/127.0.0.1:7447", "zenoh protocol 'sctp'"),
        ("zenoh://tcp/127.0.0.1", "missing ':PORT'"),
        ("zenoh://tcp/127.0.0.1:70000", "port 70000 outside"),
        ("zenoh://tcp/:7447", "missing host"),
        ("fri://127.0.0.1:abc", "port 'abc' is not a number"),
        ("fri://127.0.0.1:49938/x", "no path"),
        ("fri://127.0.0.1:49938?speed=3", "unknown option 'speed'"),
        ("fri://::1:49938", "IPv6 addresses need brackets"),
    ],
)
def test_bad_url_is_rejected_naming_url_and_problem(url: str, message: str) -> None:
    with pytest.raises(ValueError, match=message) as info:
        parse_url(url)
    assert repr(url) in str(info.value)


def test_non_loopback_bind_is_warned(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="daemon.endpoints"):
        ep = open_endpoint("fri://0.0.0.0:0")
        ep.close()
    assert any("not a loopback address" in r.message for r in caplog.records)


def test_loopback_bind_is_not_warned(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="daemon.endpoints"):
        ep = open_endpoint("fri://127.0.0.1:0")
        ep.close()
    assert not caplog.records


# --- Zenoh -----------------------------------------------------------------------------------


def joint_state(seq: int) -> JointState:
    return JointState(
        seq=seq, t_ns=seq * 1_000_000, q=np.linspace(-1, 1, N_JOINTS) + seq * 1e-3,
        dq=np.full(N_JOINTS, 0.1 * seq), state=SessionState.CMD,
    )


@pytest.fixture(scope="module")
def zenoh_pair() -> Iterator[tuple[zenoh.Session, ZenohEndpoint]]:
    """A peer standing in for the robot server (listening on a free port) and an endpoint."""
    locator = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    server = zenoh.open(keys.zenoh_config(listen=locator))
    endpoint = open_endpoint(f"zenoh://{locator}", robot="test")
    assert isinstance(endpoint, ZenohEndpoint)
    try:
        yield server, endpoint
    finally:
        endpoint.close()
        server.close()


@pytest.fixture(scope="module")
def state_publisher(zenoh_pair: tuple[zenoh.Session, ZenohEndpoint]) -> zenoh.Publisher:
    server, _ = zenoh_pair
    pub = server.declare_publisher(keys.state_key("test"))

    def matched() -> bool:
        return bool(pub.matching_status.matching)  # type: ignore[attr-defined]  # stub: bool

    assert wait_until(matched), "endpoint never subscribed"
    return pub


def drain(endpoint: ZenohEndpoint) -> None:
    while endpoint.read(0.0) is not None:
        pass


def test_zenoh_read_returns_the_published_state(
    zenoh_pair: tuple[zenoh.Session, ZenohEndpoint], state_publisher: zenoh.Publisher
) -> None:
    _, endpoint = zenoh_pair
    drain(endpoint)
    sent = joint_state(7)
    state_publisher.put(wire.encode_state(sent))
    got = endpoint.read(WAIT)
    assert got is not None
    assert (got.seq, got.t_ns, got.state) == (7, sent.t_ns, SessionState.CMD)
    np.testing.assert_array_equal(got.q, sent.q)
    np.testing.assert_array_equal(got.dq, sent.dq)


def test_zenoh_read_times_out_with_none(zenoh_pair: tuple[zenoh.Session, ZenohEndpoint]) -> None:
    _, endpoint = zenoh_pair
    drain(endpoint)
    t0 = time.monotonic()
    assert endpoint.read(0.05) is None
    assert time.monotonic() - t0 >= 0.04


def test_zenoh_malformed_payload_is_counted_and_dropped(
    zenoh_pair: tuple[zenoh.Session, ZenohEndpoint], state_publisher: zenoh.Publisher
) -> None:
    _, endpoint = zenoh_pair
    drain(endpoint)
    before = endpoint.stats["malformed"]
    state_publisher.put(b"\x93not a state")
    state_publisher.put(wire.encode_state(joint_state(8)))
    got = endpoint.read(WAIT)
    assert got is not None and got.seq == 8
    assert endpoint.stats["malformed"] == before + 1


def test_zenoh_newest_state_wins_and_the_older_is_counted(
    zenoh_pair: tuple[zenoh.Session, ZenohEndpoint], state_publisher: zenoh.Publisher
) -> None:
    _, endpoint = zenoh_pair
    drain(endpoint)
    before = endpoint.stats
    state_publisher.put(wire.encode_state(joint_state(10)))
    state_publisher.put(wire.encode_state(joint_state(11)))
    assert wait_until(lambda: endpoint.stats["states"] == before["states"] + 2)
    got = endpoint.read(WAIT)
    assert got is not None and got.seq == 11
    assert endpoint.stats["overwritten"] == before["overwritten"] + 1
    assert endpoint.read(0.0) is None


def test_zenoh_write_arrives_decoded_at_the_server(
    zenoh_pair: tuple[zenoh.Session, ZenohEndpoint],
) -> None:
    server, endpoint = zenoh_pair
    received: list[TorqueCommand] = []
    got = threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:
        received.append(wire.decode_command(sample.payload.to_bytes()))
        got.set()

    sub = server.declare_subscriber(keys.command_key("test"), on_sample)
    try:
        assert wait_until(lambda: endpoint.command_matched), "server never subscribed"
        sent = TorqueCommand(seq=3, state_seq=11, tau=np.arange(N_JOINTS, dtype=float))
        endpoint.write(sent)
        assert got.wait(WAIT), "command never arrived"
    finally:
        sub.undeclare()
    (back,) = received
    assert (back.seq, back.state_seq, back.mode) == (3, 11, CommandMode.TORQUE)
    np.testing.assert_array_equal(back.tau, sent.tau)
    assert endpoint.stats["commands"] >= 1


def test_zenoh_endpoint_declares_its_liveliness_token(
    zenoh_pair: tuple[zenoh.Session, ZenohEndpoint],
) -> None:
    server, _ = zenoh_pair
    key = keys.liveliness_key("test", "daemon")
    replies = list(server.liveliness().get(key, timeout=WAIT))
    assert [str(r.ok.key_expr) for r in replies if r.ok is not None] == [key]
