"""Telemetry: the control loop's per-tick diagnostics to Rerun, without blocking the loop.

The loop calls ``Telemetry.push(record)`` once per tick. push copies the record into a
preallocated ring of fixed size (a few µs) and returns; when the ring is full the record is dropped
and counted. A background thread drains the ring in batches and logs them with ``send_columns`` on
the duration timeline ``t`` [s], to its own ``rr.RecordingStream``.

Entity paths (joints by ``JOINT_NAMES``, links ``link1``..``link7``)::

    blending/E/<joint>  blending/E_star/<joint>  blending/sigma/<joint>
    blending/psi  blending/psi_star
    tracking/q_tilde/<joint>  tracking/s/<joint>  tracking/tau/<joint>
    tracking/tau_limit/<joint>              two series: +tau_max, -tau_max [Nm]
    adaptation/m_hat/<link>  adaptation/pi_hat/<link> (10 series)  adaptation/dDM
    adaptation/y_tilde/<joint>
    timing/compute_us  timing/rtt_us  timing/late  timing/missed
    status/safety_flags  status/session_state  status/quality  status/gate_rejected
    status/gate/<reason>  (position, step, speed, torque, gravity, period, sequence)
    arm/q/skeleton  arm/q/joints  arm/q/frames  arm/q_d/skeleton  arm/q_d/joints  (at ``arm_hz``)

The limit lines are constant; they are logged at the first and last tick of every batch, so the
time series view draws them across the plotted range.

The drain thread shares the GIL with the loop: a push can wait for it (p99 ~25 µs, max ~1 ms on
a 2-core VM, see ``bench_push``); the interpreter switch interval is the timing policy's call.

Pass ``blueprint=dashboards.blueprint.default_blueprint()`` to embed the default layout (daemon code
does not import dashboards).
"""

from __future__ import annotations

import logging
import struct
import tempfile
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from operator import itemgetter
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import rerun as rr
import rerun.blueprint as rrb

from daemon.gate import REASONS as GATE_REASONS
from protocol.robot import JOINT_NAMES, LINK_NAMES, LWR4PLUS_XML, N_JOINTS, limits

log = logging.getLogger(__name__)

# --- record layout --------------------------------------------------------------------------

#: Per-joint (7,) fields of a diagnostics record.
VECTOR_FIELDS = ("q", "dq", "q_d", "dq_d", "s", "tau", "E", "E_star", "sigma", "y_tilde")
#: Scalar fields of a diagnostics record (int-valued ones stored exactly as float64).
SCALAR_FIELDS = (
    "t",
    "psi",
    "psi_star",
    "dDM",
    "compute_us",
    "rtt_us",
    "late",
    "missed",
    "safety_flags",
    "session_state",
    "quality",
    "gate_rejected",
    *(f"gate_{r}" for r in GATE_REASONS),
)
N_PARAMS = 10 * N_JOINTS
#: Pinocchio's per-link order of the 10 inertial parameters.
PARAM_NAMES = ("m", "mc_x", "mc_y", "mc_z", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz")
RECORD_FIELDS = SCALAR_FIELDS + VECTOR_FIELDS + ("pi_hat",)

_VEC_OFF = {name: 7 * k for k, name in enumerate(VECTOR_FIELDS)}
_PI_OFF = 7 * len(VECTOR_FIELDS)
_VEC_WIDTH = _PI_OFF + N_PARAMS
_SC = {name: k for k, name in enumerate(SCALAR_FIELDS)}
_ROW_BYTES = 8 * _VEC_WIDTH
_SC_BYTES = 8 * len(SCALAR_FIELDS)

# --- entity paths ---------------------------------------------------------------------------

#: Per-joint streams: entity prefix -> what is plotted (record field, or "q_tilde" = q - q_d).
JOINT_STREAMS = {
    "blending/E": "E",
    "blending/E_star": "E_star",
    "blending/sigma": "sigma",
    "tracking/q_tilde": "q_tilde",
    "tracking/s": "s",
    "tracking/tau": "tau",
    "adaptation/y_tilde": "y_tilde",
}
TAU_LIMIT = "tracking/tau_limit"
M_HAT = "adaptation/m_hat"
PI_HAT = "adaptation/pi_hat"
#: Scalar streams: entity path -> record field.
SCALAR_STREAMS = {
    "blending/psi": "psi",
    "blending/psi_star": "psi_star",
    "adaptation/dDM": "dDM",
    "timing/compute_us": "compute_us",
    "timing/rtt_us": "rtt_us",
    "timing/late": "late",
    "timing/missed": "missed",
    "status/safety_flags": "safety_flags",
    "status/session_state": "session_state",
    "status/quality": "quality",
    "status/gate_rejected": "gate_rejected",
    **{f"status/gate/{r}": f"gate_{r}" for r in GATE_REASONS},
}
ARM = "arm"
ARM_STREAMS = (
    "arm/q/skeleton",
    "arm/q/joints",
    "arm/q/frames",
    "arm/q_d/skeleton",
    "arm/q_d/joints",
)

#: One colour per joint (matplotlib tab10), shared by the viewer and the report.
JOINT_COLORS = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
)


def joint_paths(prefix: str) -> list[str]:
    """``prefix/<joint>`` for the 7 joints."""
    return [f"{prefix}/{j}" for j in JOINT_NAMES]


def link_paths(prefix: str) -> list[str]:
    """``prefix/<link>`` for the 7 links."""
    return [f"{prefix}/{link}" for link in LINK_NAMES]


def temporal_paths() -> list[str]:
    """Every entity path Telemetry logs on the ``t`` timeline."""
    paths = [p for prefix in JOINT_STREAMS for p in joint_paths(prefix)]
    paths += joint_paths(TAU_LIMIT) + link_paths(M_HAT) + link_paths(PI_HAT)
    return paths + list(SCALAR_STREAMS) + list(ARM_STREAMS)


# --- the --rerun option ---------------------------------------------------------------------


@dataclass(frozen=True)
class RerunOption:
    """Parsed ``--rerun`` value. kind: off | spawn | connect | save; target: URL or .rrd path."""

    kind: str
    target: str | None = None


def parse_rerun_option(text: str) -> RerunOption:
    """Parse ``off``, ``spawn``, ``connect[:URL]`` or ``save:FILE.rrd``; ValueError otherwise."""
    kind, sep, rest = text.strip().partition(":")
    if kind in ("off", "spawn") and not sep:
        return RerunOption(kind)
    if kind == "connect":
        if sep and not rest:
            raise ValueError(f"--rerun {text!r}: empty URL after 'connect:'")
        return RerunOption("connect", rest or None)
    if kind == "save":
        if not rest.endswith(".rrd") or rest == ".rrd":
            raise ValueError(f"--rerun {text!r}: expected save:FILE.rrd")
        return RerunOption("save", rest)
    raise ValueError(f"--rerun {text!r}: expected one of off, spawn, connect:URL, save:FILE.rrd")


# --- Rerun helpers --------------------------------------------------------------------------

_SCALARS_DESCRIPTOR = rr.Scalars.descriptor_scalars()


def _send_scalars(
    rec: rr.RecordingStream, path: str, times: list[rr.TimeColumn], values: np.ndarray
) -> None:
    """Log ``values`` (n,) or (n, k) as n rows of k scalars (cheaper than Scalars.columns)."""
    n = values.shape[0]
    k = 1 if values.ndim == 1 else values.shape[1]
    offsets = np.arange(0, n * k + 1, k, dtype=np.int32)
    batch = rr.components.ScalarBatch(np.ascontiguousarray(values, dtype=np.float64).ravel())
    column = rr.ComponentColumn(_SCALARS_DESCRIPTOR, batch, offsets=offsets)
    rec.send_columns(path, indexes=times, columns=[column])


class _ArmKinematics:
    """Joint origins and link frames of the LWR IV+ at q (Pinocchio, from the MJCF)."""

    AXIS = 0.08  # drawn length of a frame axis [m]

    def __init__(self) -> None:
        self.model = pin.buildModelFromMJCF(str(LWR4PLUS_XML))
        if tuple(self.model.names)[1:] != JOINT_NAMES:
            raise ValueError(f"{LWR4PLUS_XML}: joints {tuple(self.model.names)[1:]}")
        self.data = self.model.createData()

    def points_and_frames(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rows of q (n, 7) -> origins (n, 8, 3) (base, joints 1..7), axes origins and vectors
        (n, 21, 3) (x, y, z of links 1..7)."""
        n = q.shape[0]
        pts = np.empty((n, N_JOINTS + 1, 3))
        rot = np.empty((n, N_JOINTS, 3, 3))
        for r in range(n):
            pin.forwardKinematics(self.model, self.data, q[r])
            for i in range(N_JOINTS + 1):
                pts[r, i] = self.data.oMi[i].translation
                if i:
                    rot[r, i - 1] = self.data.oMi[i].rotation
        origins = np.repeat(pts[:, 1:], 3, axis=1)  # (n, 21, 3)
        vectors = self.AXIS * rot.transpose(0, 1, 3, 2).reshape(n, 3 * N_JOINTS, 3)
        return pts, origins, vectors


def decimate(t: np.ndarray, hz: float, last_bin: int) -> tuple[np.ndarray, int]:
    """Indices of the first sample in each new 1/hz bin of t [s] after ``last_bin``."""
    bins = np.floor(t * hz).astype(np.int64)
    prev = np.concatenate(([last_bin], bins[:-1]))
    idx = np.flatnonzero(bins != prev)
    return idx, int(bins[-1]) if len(bins) else last_bin


# --- Telemetry ------------------------------------------------------------------------------


class Telemetry:
    """Per-tick diagnostics to Rerun through a bounded, dropping queue.

    mode: a ``--rerun`` string or RerunOption; app_id: Rerun application id; blueprint: default
    blueprint embedded in the recording; queue_size: ring capacity [records]; batch: most rows
    per send; period_s: drain period [s]; arm_hz: rate of the 3D view [Hz]; blueprint_file: a
    blueprint saved as .rbl (``python -m dashboards.blueprint FILE.rbl``) to embed instead.
    """

    def __init__(
        self,
        mode: str | RerunOption = "off",
        app_id: str = "eava",
        blueprint: rrb.BlueprintLike | None = None,
        queue_size: int = 4096,
        batch: int = 500,
        *,
        period_s: float = 0.2,
        arm_hz: float = 30.0,
        blueprint_file: str | Path | None = None,
    ) -> None:
        self.option = mode if isinstance(mode, RerunOption) else parse_rerun_option(mode)
        if queue_size < 1 or batch < 1:
            raise ValueError(f"Telemetry: queue_size={queue_size}, batch={batch}; both must be ≥ 1")
        self._capacity = int(queue_size)
        self._batch = int(batch)
        self._period_s = float(period_s)
        self._arm_hz = float(arm_hz)
        self._head = 0  # records accepted (written by push only)
        self._tail = 0  # records taken by the drain thread (written by it only)
        self._dropped = 0
        self._sent = 0
        self._errors = 0
        self._accepting = True
        self._checked = False
        self._fast = False  # record arrays are contiguous float64: copy raw bytes
        self._get_vectors = itemgetter(*VECTOR_FIELDS, "pi_hat")
        self._get_scalars = itemgetter(*SCALAR_FIELDS)
        self.recording: rr.RecordingStream | None = None
        self._thread: threading.Thread | None = None
        self._off = self.option.kind == "off"
        if self._off:
            return

        self._vectors = np.zeros((self._capacity, _VEC_WIDTH))
        self._scalars = np.zeros((self._capacity, len(SCALAR_FIELDS)))
        self._vec_bytes = memoryview(self._vectors.data).cast("B")
        self._sc_bytes = memoryview(self._scalars.data).cast("B")
        self._pack_scalars = struct.Struct(f"={len(SCALAR_FIELDS)}d").pack_into
        self._tau_max = np.asarray(limits().tau_max, dtype=float)
        self._arm = _ArmKinematics()
        self._arm_bin = -(2**62)
        self.recording = rr.RecordingStream(app_id)
        self._connect(blueprint)
        if blueprint_file is not None:  # a saved .rbl (the daemon cannot import dashboards)
            self.recording.log_file_from_path(Path(blueprint_file))
        self._log_static()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="telemetry", daemon=True)
        self._thread.start()

    # -- loop side --------------------------------------------------------------------------

    def push(self, record: Mapping[str, Any]) -> None:
        """Copy one tick's diagnostics into the queue; when full, drop and count. Never blocks."""
        head = self._head
        if self._off:
            self._head = head + 1
            return
        if head - self._tail >= self._capacity or not self._accepting:
            self._dropped += 1
            return
        if not self._checked:
            self._fast = _check_record(record)
            self._checked = True
        slot = head % self._capacity
        vectors = self._get_vectors(record)
        if self._fast:  # one bytes join + one memcpy: ~2x cheaper than np.concatenate
            row = _ROW_BYTES * slot
            try:
                self._vec_bytes[row : row + _ROW_BYTES] = b"".join(vectors)
            except (TypeError, ValueError):  # layout changed since the first record
                np.concatenate(vectors, out=self._vectors[slot], casting="same_kind")
        else:
            np.concatenate(vectors, out=self._vectors[slot], casting="same_kind")
        self._pack_scalars(self._sc_bytes, _SC_BYTES * slot, *self._get_scalars(record))
        self._head = head + 1

    @property
    def pushed(self) -> int:
        """Records accepted (in mode off: push calls)."""
        return self._head

    @property
    def dropped(self) -> int:
        """Records dropped because the queue was full (or after close)."""
        return self._dropped

    @property
    def sent(self) -> int:
        """Records logged to Rerun so far."""
        return self._sent

    @property
    def errors(self) -> int:
        """Batches the drain thread failed to log."""
        return self._errors

    @property
    def queued(self) -> int:
        """Records waiting in the queue."""
        return self._head - self._tail

    def close(self) -> None:
        """Stop accepting, log everything queued, join the thread, flush and close the sink."""
        self._accepting = False
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
        if self.recording is not None:
            # disconnect flushes the sink (and writes the .rrd footer in save mode); an
            # unreachable viewer costs Rerun's own connection timeout here, then data is dropped
            self.recording.disconnect()
            self.recording = None

    def __enter__(self) -> Telemetry:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- setup ------------------------------------------------------------------------------

    def _connect(self, blueprint: rrb.BlueprintLike | None) -> None:
        rec, opt = self.recording, self.option
        assert rec is not None
        if opt.kind == "spawn":
            rec.spawn(default_blueprint=blueprint)
        elif opt.kind == "connect":
            rec.connect_grpc(opt.target, default_blueprint=blueprint)
        elif opt.kind == "save":
            assert opt.target is not None
            Path(opt.target).parent.mkdir(parents=True, exist_ok=True)
            rec.save(opt.target, default_blueprint=blueprint)

    def _log_static(self) -> None:
        """Series names and colours, limit styling, 3D styling: once, static."""
        rec = self.recording
        assert rec is not None
        for prefix in JOINT_STREAMS:
            for j, path in enumerate(joint_paths(prefix)):
                style = rr.SeriesLines(colors=[JOINT_COLORS[j]], names=[JOINT_NAMES[j]])
                rec.log(path, style, static=True)
        for j, path in enumerate(joint_paths(TAU_LIMIT)):
            names = [f"+tau_max {JOINT_NAMES[j]}", f"-tau_max {JOINT_NAMES[j]}"]
            rec.log(path, rr.SeriesLines(colors=[(200, 0, 0)] * 2, names=names), static=True)
        for i, path in enumerate(link_paths(M_HAT)):
            style = rr.SeriesLines(colors=[JOINT_COLORS[i]], names=[f"m{i + 1}"])
            rec.log(path, style, static=True)
        for path in link_paths(PI_HAT):
            rec.log(path, rr.SeriesLines(names=list(PARAM_NAMES)), static=True)
        for path, field in SCALAR_STREAMS.items():
            rec.log(path, rr.SeriesLines(names=[field]), static=True)
        rec.log(ARM, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        n = N_JOINTS + 1
        solid, ghost = (255, 128, 0, 255), (160, 160, 160, 90)
        for name, color in (("q", solid), ("q_d", ghost)):
            strip = rr.LineStrips3D.from_fields(radii=[0.03], colors=[color])
            rec.log(f"arm/{name}/skeleton", strip, static=True)
            joints = rr.Points3D.from_fields(radii=[0.045] * n, colors=[color] * n)
            rec.log(f"arm/{name}/joints", joints, static=True)
        axes = [(230, 0, 0), (0, 200, 0), (0, 80, 255)] * N_JOINTS
        frames = rr.Arrows3D.from_fields(colors=axes, radii=[0.004] * len(axes))
        rec.log("arm/q/frames", frames, static=True)

    # -- drain side -------------------------------------------------------------------------

    def _run(self) -> None:
        while True:
            stopping = self._stop.wait(self._period_s)
            self._drain()
            if stopping:
                return

    def _drain(self) -> None:
        """Log what is queued now, in chunks of at most ``batch`` rows (no chasing new rows)."""
        head = self._head
        while True:
            tail = self._tail
            n = min(head - tail, self._batch)
            if n <= 0:
                return
            idx = np.arange(tail, tail + n) % self._capacity
            vectors, scalars = self._vectors[idx], self._scalars[idx]  # copies
            self._tail = tail + n  # slots free for push again
            try:
                self._send(vectors, scalars)
                self._sent += n
            except Exception:  # keep draining: telemetry must not take the loop down
                self._errors += 1
                log.exception("telemetry: failed to log a batch of %d records", n)

    def _send(self, vectors: np.ndarray, scalars: np.ndarray) -> None:
        rec = self.recording
        assert rec is not None
        t = scalars[:, _SC["t"]]
        times = [rr.TimeColumn("t", duration=t)]
        q = vectors[:, _VEC_OFF["q"] : _VEC_OFF["q"] + 7]
        q_d = vectors[:, _VEC_OFF["q_d"] : _VEC_OFF["q_d"] + 7]
        for prefix, field in JOINT_STREAMS.items():
            if field == "q_tilde":
                block = q - q_d
            else:
                block = vectors[:, _VEC_OFF[field] : _VEC_OFF[field] + 7]
            for j, path in enumerate(joint_paths(prefix)):
                _send_scalars(rec, path, times, block[:, j])
            time.sleep(0)  # let the control thread take the GIL
        ends = [rr.TimeColumn("t", duration=t[[0, -1]])]
        for j, path in enumerate(joint_paths(TAU_LIMIT)):
            lim = self._tau_max[j]
            _send_scalars(rec, path, ends, np.array([[lim, -lim], [lim, -lim]]))
        pi_hat = vectors[:, _PI_OFF:].reshape(-1, N_JOINTS, 10)
        for i, link in enumerate(LINK_NAMES):
            _send_scalars(rec, f"{M_HAT}/{link}", times, pi_hat[:, i, 0])
            _send_scalars(rec, f"{PI_HAT}/{link}", times, pi_hat[:, i])
        time.sleep(0)
        for path, field in SCALAR_STREAMS.items():
            _send_scalars(rec, path, times, scalars[:, _SC[field]])
        time.sleep(0)
        idx, self._arm_bin = decimate(t, self._arm_hz, self._arm_bin)
        if len(idx):
            self._send_arm(t[idx], q[idx], q_d[idx])

    def _send_arm(self, t: np.ndarray, q: np.ndarray, q_d: np.ndarray) -> None:
        rec = self.recording
        assert rec is not None
        n = len(t)
        times = [rr.TimeColumn("t", duration=t)]
        for name, qq in (("q", q), ("q_d", q_d)):
            pts, origins, vectors = self._arm.points_and_frames(qq)
            strips = rr.LineStrips3D.columns(strips=list(pts))
            rec.send_columns(f"arm/{name}/skeleton", indexes=times, columns=strips)
            joints = rr.Points3D.columns(positions=pts.reshape(-1, 3)).partition([pts.shape[1]] * n)
            rec.send_columns(f"arm/{name}/joints", indexes=times, columns=joints)
            if name == "q":
                arrows = rr.Arrows3D.columns(
                    origins=origins.reshape(-1, 3), vectors=vectors.reshape(-1, 3)
                ).partition([origins.shape[1]] * n)
                rec.send_columns("arm/q/frames", indexes=times, columns=arrows)


def _check_record(record: Mapping[str, Any]) -> bool:
    """ValueError naming the first missing or mis-shaped field of a diagnostics record.

    Returns whether every array is a C-contiguous float64 ndarray (raw-byte copy allowed)."""
    missing = [k for k in RECORD_FIELDS if k not in record]
    if missing:
        raise ValueError(f"Telemetry.push: record lacks {', '.join(missing)}")
    for k in VECTOR_FIELDS:
        if np.shape(record[k]) != (N_JOINTS,):
            raise ValueError(f"Telemetry.push: {k} has shape {np.shape(record[k])}, expected (7,)")
    if np.shape(record["pi_hat"]) != (N_PARAMS,):
        raise ValueError(f"Telemetry.push: pi_hat has shape {np.shape(record['pi_hat'])}, (70,)")
    for k in SCALAR_FIELDS:
        if np.ndim(record[k]) != 0:
            raise ValueError(f"Telemetry.push: {k} must be a scalar")
    arrays = [record[k] for k in (*VECTOR_FIELDS, "pi_hat")]
    return all(
        isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous for a in arrays
    )


# --- benchmark ------------------------------------------------------------------------------


def synthetic_record(i: int, dt: float = 1e-3) -> dict[str, Any]:
    """A plausible diagnostics record for tick i (for benchmarks and demos)."""
    t = i * dt
    ph = np.arange(N_JOINTS) * 0.4
    q_d = 0.3 * np.sin(1.57 * t + ph)
    q = q_d + 0.05 * np.exp(-t) * np.cos(3 * t + ph)
    rec: dict[str, Any] = {
        "t": t,
        "psi": 0.1 * np.exp(-t),
        "psi_star": 0.08 * (1 - np.exp(-t)),
        "dDM": 1e-6,
        "compute_us": 150.0,
        "rtt_us": 300.0,
        "late": 0,
        "missed": 0,
        "safety_flags": 0,
        "gate_rejected": 0,
        **{f"gate_{r}": 0 for r in GATE_REASONS},
        "session_state": 2,
        "quality": 3,
    }
    for k in VECTOR_FIELDS:
        rec[k] = np.cos(t + ph)
    rec.update(q=q, q_d=q_d, pi_hat=np.linspace(0.1, 2.6, N_PARAMS))
    return rec


def bench_push(mode: str = "off", n: int = 3000, period_s: float = 1e-3) -> dict[str, float]:
    """Time push() over n ticks paced at period_s [s] (spin-wait); returns µs statistics.

    Each tick first builds a fresh record (untimed), as the controller would just before push.
    mode 'save' writes to a temporary .rrd; the drain thread runs meanwhile, as in the daemon.
    """
    with tempfile.TemporaryDirectory() as tmp:
        if mode == "save":
            mode = f"save:{tmp}/bench.rrd"
        tel = Telemetry(mode)
        cost = np.empty(n)
        clock = time.perf_counter_ns
        deadline = clock()
        for i in range(n):
            deadline += int(period_s * 1e9)
            while clock() < deadline:
                pass
            rec = synthetic_record(i, period_s)
            t0 = clock()
            tel.push(rec)
            cost[i] = clock() - t0
        tel.close()
    us = cost / 1e3
    return {
        "mean_us": float(us.mean()),
        "p50_us": float(np.percentile(us, 50)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(us.max()),
        "dropped": float(tel.dropped),
    }


if __name__ == "__main__":
    for m in ("off", "save"):
        stats = bench_push(m)
        print(f"push() mode={m}: " + ", ".join(f"{k}={v:.2f}" for k, v in stats.items()))
