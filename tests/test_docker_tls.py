"""docker/: the compose profile "secure" (robot server, daemon and router with mutual TLS and the
access control, the certificates mounted read-only) and zenoh-router-tls.json5, whose access
control is the project's; a router process from that file carries a lockstep run between real
``eava sim --tls`` and ``eava daemon --tls`` processes that know only the router."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import json5
import pytest
import yaml

from experiments.certs import init
from experiments.cli import build_parser
from experiments.config import load
from experiments.transport import free_port
from protocol import zenoh_config

DOCKER = Path(__file__).resolve().parents[1] / "docker"
ROUTER_TLS = DOCKER / "zenoh-router-tls.json5"
CERTS_IN_IMAGE = "/home/eava/certs"
ROUTER_SCRIPT = """
import json, sys, threading, zenoh
cfg = zenoh.Config.from_file(sys.argv[1])
certs = sys.argv[4]
cfg.insert_json5("listen/endpoints", json.dumps([sys.argv[2]]))
cfg.insert_json5("connect/endpoints", json.dumps([sys.argv[3]]))
for key, name in (("root_ca_certificate", "ca.pem"), ("listen_certificate", "router.pem"),
                  ("listen_private_key", "router.key"), ("connect_certificate", "router.pem"),
                  ("connect_private_key", "router.key")):
    cfg.insert_json5("transport/link/tls/" + key, json.dumps(certs + "/" + name))
s = zenoh.open(cfg)
print("router ready", flush=True)
threading.Event().wait()
"""


@pytest.fixture(scope="module")
def services() -> dict[str, dict[str, Any]]:
    return yaml.safe_load((DOCKER / "compose.yaml").read_text())["services"]


def _argv(svc: dict[str, Any]) -> list[str]:
    return [str(a) for a in svc["command"]]


def _defaults(text: str) -> str:
    """``${X:-d}`` -> d, as compose does with X unset."""
    import re

    return re.sub(r"\$\{\w+:-([^}]*)\}", r"\1", text)


def test_the_secure_profile_runs_server_daemon_and_router_with_mounted_certificates(
    services: dict[str, dict[str, Any]],
) -> None:
    for name in ("sim-tls", "daemon-tls", "router-tls"):
        assert services[name]["profiles"] == ["secure"], name
    for name in ("sim-tls", "daemon-tls"):
        argv = [_defaults(a) for a in _argv(services[name])]
        build_parser(argv).parse_args(argv)  # the real eava parser accepts it
        assert argv[argv.index("--tls") + 1] == CERTS_IN_IMAGE
        mounts = [_defaults(v) for v in services[name]["volumes"]]
        assert f"../certs:{CERTS_IN_IMAGE}:ro" in mounts
    sim = [_defaults(a) for a in _argv(services["sim-tls"])]
    assert sim[sim.index("--listen") + 1] == "tls/0.0.0.0:7447"
    daemon = [_defaults(a) for a in _argv(services["daemon-tls"])]
    assert daemon[daemon.index("--endpoint") + 1] == "zenoh://tls/sim-tls:7447"
    health = " ".join(services["sim-tls"]["healthcheck"]["test"])
    assert "/proc/net/tcp" in health and "create_connection" not in health  # no refused link
    router = services["router-tls"]
    volumes = [_defaults(v) for v in router["volumes"]]
    assert "./zenoh-router-tls.json5:/etc/zenoh/router.json5:ro" in volumes
    assert "../certs:/etc/zenoh/certs:ro" in volumes
    assert _defaults(_argv(router)[-1]) == "tls/sim-tls:7447"


def test_the_tls_router_config_has_the_projects_access_control_and_mtls(tmp_path: Path) -> None:
    d = json5.loads(ROUTER_TLS.read_text())
    assert d["mode"] == "router" and d["listen"]["endpoints"] == ["tls/0.0.0.0:7447"]
    assert d["access_control"] == zenoh_config.access_control()
    link = d["transport"]["link"]
    assert link["protocols"] == ["tls"]
    init(tmp_path / "certs")
    ours = zenoh_config.tls(tmp_path / "certs", "router")["link"]["tls"]
    assert set(link["tls"]) == set(ours)
    for key, value in ours.items():  # the same settings, the files where compose mounts them
        want = f"/etc/zenoh/certs/{Path(value).name}" if isinstance(value, str) else value
        assert link["tls"][key] == want, key
    assert zenoh_config.weakened(d) == []


def test_sim_and_daemon_over_tls_meet_through_the_tls_router(tmp_path: Path) -> None:
    certs = tmp_path / "certs"
    init(certs)
    sim_port, router_port = free_port(), free_port()
    src = str(load("exp1").source)
    tls = ["--tls", str(certs)]
    router = subprocess.Popen(
        [sys.executable, "-c", ROUTER_SCRIPT, str(ROUTER_TLS), f"tls/127.0.0.1:{router_port}",
         f"tls/127.0.0.1:{sim_port}", str(certs)], stdout=subprocess.PIPE, text=True)
    sim = None
    try:
        assert router.stdout is not None and "router ready" in router.stdout.readline()
        sim = subprocess.Popen(
            [sys.executable, "-m", "experiments.cli", "sim", "--scenario", src, "--lockstep",
             "--duration", "0.5", "--listen", f"tls/127.0.0.1:{sim_port}", *tls, "--stats",
             str(tmp_path / "sim.json")], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        daemon = subprocess.run(
            [sys.executable, "-m", "experiments.cli", "daemon", "--controller", "ca-eava",
             "--config", src, "--endpoint", f"zenoh://tls/127.0.0.1:{router_port}", *tls,
             "--duration", "0.5", "--watchdog", "5", "--rate-limit", "1e6",
             "--summary", str(tmp_path / "daemon.json")],
            capture_output=True, text=True, timeout=180)
        assert daemon.returncode == 0, daemon.stdout[-2000:] + daemon.stderr[-2000:]
        summary = json.loads((tmp_path / "daemon.json").read_text())
        assert summary["commanded"] == 500 and not summary["stopped"]
        assert summary["security"]["refused_links"] == 0
        sim.wait(timeout=30)
        stats = json.loads((tmp_path / "sim.json").read_text())
        assert stats["steps"] == 500
        assert stats["security"]["refused_links"] == 0 and stats["security"]["denied_total"] == 0
    finally:
        for p in (sim, router):
            if p is not None and p.poll() is None:
                p.terminate()
                p.wait(timeout=10)
