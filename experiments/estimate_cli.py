"""``eava estimate``: what an estimate file (``daemon.estimate``) says about the arm, its payload.

    eava estimate show FILE               per link: mass, COM, principal inertias vs nominal;
                                          for link 7 the payload it implies
    eava estimate export FILE --mjcf      the payload as an MJCF <inertial .../>
    eava estimate export FILE --urdf      the payload as a URDF <inertial> block

The payload is link 7's estimate minus the nominal link 7 (parameters about the link-7 frame add
up): mass m_p = m - m_0, COM c_p = (h - h_0) / m_p, inertia about c_p by the parallel-axis
theorem Theta_c = Theta_o - m_p (|c_p|^2 I - c_p c_p^T). Both exports are in the link-7 frame,
the inertia about the payload's COM.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass

import numpy as np

from daemon.control.pseudo_inertia import _sym3
from daemon.errors import EstimateError
from daemon.estimate import Estimate, load_estimate
from protocol.robot import N_JOINTS

PAYLOAD_LINK = N_JOINTS  # the flange link
SECOND_MOMENT_FLOOR = 1e-9  # [kg m^2]: export floor of the COM second moments (see _physical)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``eava estimate`` options."""
    sub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    show = sub.add_parser("show", help="per link: mass, COM, principal inertias vs nominal")
    show.add_argument("file", metavar="FILE.json")
    export = sub.add_parser("export", help="the payload as an MJCF or URDF inertial")
    export.add_argument("file", metavar="FILE.json")
    fmt = export.add_mutually_exclusive_group(required=True)
    fmt.add_argument("--mjcf", action="store_true", help="<inertial pos mass fullinertia/>")
    fmt.add_argument("--urdf", action="store_true", help="<inertial><origin/><mass/><inertia/>")


@dataclass(frozen=True)
class Body:
    """A rigid body in the link frame: mass [kg], com (3,) [m], inertia (3, 3) about the COM
    [kg m^2]."""

    mass: float
    com: np.ndarray
    inertia: np.ndarray

    @staticmethod
    def from_pi(pi: np.ndarray) -> Body:
        """From a parameter vector (10,) [m, m c, inertia about the origin] (mass must be != 0)."""
        m = float(pi[0])
        c = np.asarray(pi[1:4], dtype=float) / m
        theta_o = _sym3(np.asarray(pi[4:10], dtype=float))
        theta_c = theta_o - m * (float(c @ c) * np.eye(3) - np.outer(c, c))  # parallel axis
        return Body(m, c, 0.5 * (theta_c + theta_c.T))

    @property
    def principal(self) -> np.ndarray:
        """Principal inertias about the COM (3,) [kg m^2], ascending."""
        return np.linalg.eigvalsh(self.inertia)

    @property
    def physical(self) -> bool:
        """Whether the inertia about the COM is that of a real mass distribution (its second
        moments tr(I)/2 - I are positive definite: principal inertias > 0, triangle inequality)."""
        return bool(np.linalg.eigvalsh(_second_moment(self.inertia)).min() > 0)


def _second_moment(theta: np.ndarray) -> np.ndarray:
    """Sigma = tr(Theta)/2 I - Theta (eq. 3's block)."""
    return 0.5 * np.trace(theta) * np.eye(3) - theta


def _physical(theta: np.ndarray, floor: float = SECOND_MOMENT_FLOOR) -> np.ndarray:
    """The inertia with its second moments' eigenvalues raised to ``floor`` [kg m^2] (the nearest
    real mass distribution along the same principal axes; unchanged if they all are above)."""
    w, v = np.linalg.eigh(_second_moment(theta))
    sigma = (v * np.maximum(w, floor)) @ v.T
    return np.trace(sigma) * np.eye(3) - sigma


def payload_pi(est: Estimate, nominal_pi: np.ndarray) -> np.ndarray | None:
    """Link 7's estimate minus its nominal (10,), or None if the file has no link 7."""
    if PAYLOAD_LINK not in est.links:
        return None
    k = 10 * (PAYLOAD_LINK - 1)
    return np.asarray(est.links[PAYLOAD_LINK], dtype=float) - nominal_pi[k : k + 10]


def payload(est: Estimate, nominal_pi: np.ndarray) -> Body:
    """The payload the file implies; EstimateError if it has no link 7 or the mass is <= 0."""
    d = payload_pi(est, nominal_pi)
    if d is None:
        raise EstimateError(est.path, f"links.{PAYLOAD_LINK}", "not in the file: no payload")
    if not d[0] > 0:
        raise EstimateError(est.path, f"links.{PAYLOAD_LINK}.pi",
                            f"implied payload mass {d[0]:.4g} kg <= 0: no payload to export")
    return Body.from_pi(d)


def _v(a: np.ndarray, fmt: str = "{:.4g}") -> str:
    return "(" + ", ".join(fmt.format(float(x)) for x in a) + ")"


def show(est: Estimate, nominal_pi: np.ndarray) -> str:
    """The ``show`` text."""
    lines = [f"estimate file {est.path}: task {est.task}, controller {est.controller}, "
             f"saved {est.saved_utc}, model sha256 {est.model_sha256[:12]}..."]
    for link, pi in est.links.items():
        b = Body.from_pi(pi)
        n = Body.from_pi(nominal_pi[10 * (link - 1) : 10 * link])
        lines += [
            f"{f'link {link}':<32}{'estimate':<38}nominal",
            f"{'  mass [kg]':<32}{b.mass:<38.4f}{n.mass:.4f}",
            f"{'  COM [m]':<32}{_v(b.com):<38}{_v(n.com)}",
            f"{'  principal inertias [kg m^2]':<32}{_v(b.principal):<38}{_v(n.principal)}",
        ]
    d = payload_pi(est, nominal_pi)
    if d is None:
        lines.append(f"payload: link {PAYLOAD_LINK} is not in the file")
    elif not d[0] > 0:
        lines.append(f"payload implied by link {PAYLOAD_LINK}: mass {d[0]:.4f} kg <= 0 "
                     f"(the estimate is lighter than the nominal link: no payload)")
    else:
        p = Body.from_pi(d)
        lines += [
            f"payload implied by link {PAYLOAD_LINK} (estimate - nominal, link-{PAYLOAD_LINK} "
            "frame)",
            f"{'  mass [kg]':<32}{p.mass:.4f}",
            f"{'  COM [m]':<32}{_v(p.com)}",
            f"{'  principal inertias [kg m^2]':<32}{_v(p.principal)} about its COM",
        ]
        if not p.physical:
            lines.append("  (not a real mass distribution: the run did not identify the "
                         "payload's inertia; export raises its second moments to "
                         f"{SECOND_MOMENT_FLOOR:g} kg m^2)")
    return "\n".join(lines)


def _g(x: float) -> str:
    return f"{x:.9g}"


def export(est: Estimate, nominal_pi: np.ndarray, kind: str) -> str:
    """The payload as an MJCF (``kind`` "mjcf") or URDF ("urdf") inertial element."""
    p = payload(est, nominal_pi)
    theta = _physical(p.inertia)
    note = ""
    if not p.physical:
        note = (f"<!-- the estimate's payload inertia about its COM is not a real mass "
                f"distribution (principal inertias {_v(p.principal)} kg m^2): second moments "
                f"raised to {SECOND_MOMENT_FLOOR:g} kg m^2 -->\n")
    (ixx, ixy, ixz), (_, iyy, iyz), (_, _, izz) = theta.tolist()
    pos = " ".join(_g(x) for x in p.com)
    if kind == "mjcf":
        full = " ".join(_g(x) for x in (ixx, iyy, izz, ixy, ixz, iyz))
        return f'{note}<inertial pos="{pos}" mass="{_g(p.mass)}" fullinertia="{full}"/>'
    if kind == "urdf":
        return (f'{note}<inertial>\n  <origin xyz="{pos}" rpy="0 0 0"/>\n'
                f'  <mass value="{_g(p.mass)}"/>\n'
                f'  <inertia ixx="{_g(ixx)}" ixy="{_g(ixy)}" ixz="{_g(ixz)}" iyy="{_g(iyy)}" '
                f'iyz="{_g(iyz)}" izz="{_g(izz)}"/>\n</inertial>')
    raise ValueError(f"export: kind must be 'mjcf' or 'urdf', got {kind!r}")


def main(args: argparse.Namespace) -> int:
    """``eava estimate show|export``; EstimateError (exit 2 via the CLI) for a bad file."""
    from daemon.control.model import NominalModel

    est = load_estimate(args.file)
    nominal_pi = np.asarray(NominalModel().pi_nominal)
    if args.action == "show":
        text = show(est, nominal_pi)
    else:
        text = export(est, nominal_pi, "mjcf" if args.mjcf else "urdf")
    print(text)
    if args.action == "export" and text.startswith("<!--"):
        print("eava estimate: payload inertia not identified: second moments raised to "
              f"{SECOND_MOMENT_FLOOR:g} kg m^2 (see the comment)", file=sys.stderr)
    return 0
