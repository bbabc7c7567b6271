"""Default Rerun layout for the daemon's telemetry: one tab per concern of the paper.

Tabs: blending (E*, σ, ψ, ψ*, E), adaptation (m̂, π̂, ΔD_M, ỹ), tracking (q̃, s, τ with ±τ_max),
timing (compute, rtt, late, missed, status), 3D (the arm at q, ghost at q_d). Entity paths are
those of the schema, ``daemon.diagnostics``.
"""

from __future__ import annotations

import rerun as rr
import rerun.blueprint as rrb

from daemon.diagnostics import ARM, FIELDS
from protocol.robot import JOINT_NAMES, LINK_NAMES


def _series(name: str, *fields: str) -> rrb.TimeSeriesView:
    """A time series view of the schema's fields (every joint or link of each)."""
    return rrb.TimeSeriesView(name=name, origin="/", contents=[FIELDS[f].query() for f in fields])


def _paths(field: str) -> list[str]:
    return FIELDS[field].paths()


def _blending() -> rrb.Container:
    return rrb.Vertical(
        _series("E* — eAVA weight (16)", "E_star"),
        _series("σ — internal state (12)", "sigma"),
        _series("ψ, ψ* — uncertainty measure (18)–(19)", "psi", "psi_star"),
        _series("E — AVA weight (10)", "E"),
        name="blending",
    )


def _adaptation() -> rrb.Container:
    per_link = [
        rrb.TimeSeriesView(name=f"π̂ {link}", origin="/", contents=[path])
        for link, path in zip(LINK_NAMES, _paths("pi_hat"), strict=True)
    ]
    return rrb.Horizontal(
        rrb.Vertical(
            _series("m̂ — estimated link masses [kg]", "m_hat"),
            _series("ΔD_M — parameter update (5)", "dDM"),
            _series("ỹ — prediction error [Nm]", "y_tilde"),
        ),
        rrb.Grid(*per_link, grid_columns=2, name="π̂ per link"),
        column_shares=[1, 1],
        name="adaptation",
    )


def _tracking() -> rrb.Container:
    tau = [
        rrb.TimeSeriesView(name=f"τ {j} [Nm]", origin="/", contents=[path, lim])
        for j, path, lim in zip(JOINT_NAMES, _paths("tau"), _paths("tau_limit"), strict=True)
    ]
    return rrb.Vertical(
        _series("q̃ = q − q_d [rad]", "q_tilde"),
        _series("s — sliding variable [rad/s]", "s"),
        rrb.Grid(*tau, grid_columns=4, name="τ with ±τ_max"),
        row_shares=[1, 1, 2],
        name="tracking",
    )


def _timing() -> rrb.Container:
    status = [f.name for f in FIELDS.values() if f.group == "status"]
    return rrb.Vertical(
        _series("compute, rtt [µs]", "compute_us", "rtt_us"),
        _series("late, missed [ticks]", "late", "missed"),
        _series("safety flags, session state, quality", *status),
        name="timing",
    )


def default_blueprint() -> rrb.Blueprint:
    """The default layout: tabs blending, adaptation, tracking, timing, 3D; timeline ``t``."""
    return rrb.Blueprint(
        rrb.Tabs(
            _blending(),
            _adaptation(),
            _tracking(),
            _timing(),
            rrb.Spatial3DView(name="3D", origin=ARM),
            active_tab=0,
        ),
        rrb.TimePanel(timeline="t"),
        collapse_panels=False,
    )


def serve_web(
    recording: rr.RecordingStream | None = None,
    *,
    grpc_port: int = 9876,
    web_port: int = 9090,
    open_browser: bool = False,
    blueprint: rrb.Blueprint | None = None,
) -> str:
    """Serve ``recording`` over gRPC and Rerun's web viewer over HTTP; returns the viewer URL.

    recording: a stream with no other sink (``None``: the global one); the servers live as long
    as the process and the stream.
    """
    grpc_url = rr.serve_grpc(
        grpc_port=grpc_port,
        default_blueprint=blueprint if blueprint is not None else default_blueprint(),
        recording=recording,
    )
    rr.serve_web_viewer(web_port=web_port, open_browser=open_browser, connect_to=grpc_url)
    return f"http://localhost:{web_port}/?url={grpc_url}"


def save(path: str, app_id: str = "eava") -> None:
    """Write the default blueprint to an .rbl file (for processes that cannot import this)."""
    default_blueprint().save(app_id, path)


if __name__ == "__main__":
    import sys

    save(sys.argv[1] if len(sys.argv) > 1 else "eava.rbl")
