"""protocol.zenoh_log: zenoh's own log lines counted (refused TLS links, ACL denials); the
process-level capture is exercised by tests/test_zenoh_tls.py through eava sim."""

from __future__ import annotations

import io

from protocol.zenoh_log import ZenohLog

ZID = "f38649f5d887812485152e3187c72267"
FIRST = (f"2026-12-15T09:11:50.9Z TRACE  rx-1 ThreadId(10) demux{{zid=3ce1 src=north/f386:1}}: "
         f"zenoh::net::routing::interceptor::access_control: {ZID} on Interface(lo)+"
         f"CertCommonName(observer)+Transport(Tls)+{ZID} is unauthorized to Put (ingress) on "
         f"eava/lwr/command")
CACHED = (f"2026-12-15T09:11:50.9Z TRACE  rx-0 ThreadId(09) demux{{zid=3ce1}}: "
          f"zenoh::net::routing::interceptor::access_control: Using cached result: {ZID} is "
          f"unauthorized to Put (ingress) on eava/lwr/command")
ALLOWED = (f"2026-12-15T09:11:50.9Z TRACE  rx-0 ThreadId(09) demux{{zid=3ce1}}: "
           f"zenoh::net::routing::interceptor::access_control: Using cached result: {ZID} is "
           f"authorized to Put (ingress) on eava/lwr/command")
NO_CERT = ("\x1b[2m2026-12-15T09:11:22.66Z\x1b[0m \x1b[33m WARN\x1b[0m acc-0 ThreadId(05) "
           "\x1b[2mzenoh_link_tls::unicast\x1b[0m\x1b[2m:\x1b[0m peer sent no certificates. "
           "Hint: increase the system open file limit.")
OTHER = ("2026-12-15T09:14:04.41Z  WARN acc-0 ThreadId(06) zenoh_link_tls::unicast: received "
         "fatal alert: UnknownCA. Hint: increase the system open file limit.")
ELSE = ("2026-12-15T09:14:04.41Z  WARN ThreadId(01) zenoh::net::runtime::orchestrator: Scouting "
        "delay elapsed before start conditions are met.")


def test_denials_are_counted_per_message_and_peer_and_logged_once() -> None:
    out = io.StringIO()
    tap = ZenohLog(echo=out, prefix="eava sim: zenoh")
    for line in (FIRST, CACHED, CACHED, ALLOWED):
        tap.feed(line.encode())
    c = tap.counts()
    assert c["denied_total"] == 2  # the uncached line: a new link's permissions being computed
    assert c["denied"] == {"Put eava/lwr/command": 2}
    assert c["by_peer"] == {"observer": 2}  # the zid's common name, from the uncached line
    assert c["refused_links"] == 0
    assert out.getvalue().splitlines() == [
        "eava sim: zenoh: access control denied Put eava/lwr/command from observer (further "
        "ones only counted)"]


def test_refused_tls_handshakes_are_counted_and_other_warnings_only_logged() -> None:
    out = io.StringIO()
    tap = ZenohLog(echo=out)
    for line in (NO_CERT, OTHER, ELSE):
        tap.feed(line.encode())
    assert tap.counts()["refused_links"] == 2
    assert out.getvalue().splitlines() == [  # without zenoh's misleading open-file-limit hint
        "zenoh: refused a TLS link: peer sent no certificates.",
        "zenoh: refused a TLS link: received fatal alert: UnknownCA.",
        "zenoh: Scouting delay elapsed before start conditions are met."]
