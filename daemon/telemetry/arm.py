"""The 3D view of telemetry: the arm at q (skeleton, joints, link frames), a ghost at q_d.

Entities under ``ARM`` (``daemon.diagnostics``): ``arm/q/skeleton``, ``arm/q/joints``,
``arm/q/frames``, ``arm/q_d/skeleton``, ``arm/q_d/joints``, decimated to ``hz``. The kinematics
reuse the controller's Pinocchio model when given one (with data of their own: the drain thread
never touches the controller's).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import rerun as rr

from daemon.control.model import NominalModel
from daemon.diagnostics import ARM
from protocol.robot import JOINT_NAMES, LWR4PLUS_XML, N_JOINTS


class ArmKinematics:
    """Joint origins and link frames of the LWR IV+ at q (Pinocchio, from the MJCF).

    model: the controller's model (its joint placements; None: built from the MJCF)."""

    AXIS = 0.08  # drawn length of a frame axis [m]

    def __init__(self, model: pin.Model | None = None) -> None:
        self.model = model if model is not None else pin.buildModelFromMJCF(str(LWR4PLUS_XML))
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


class ArmView:
    """The 3D view at ``hz`` [Hz]; nominal: the controller's model to reuse (None: its own)."""

    def __init__(self, hz: float, nominal: NominalModel | None = None) -> None:
        self.hz = float(hz)
        self.kinematics = ArmKinematics(nominal.model if nominal is not None else None)
        self._bin = -(2**62)

    @staticmethod
    def log_static(rec: rr.RecordingStream) -> None:
        """View coordinates and the styling of the arm and its ghost: once, static."""
        rec.log(ARM, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        n = N_JOINTS + 1
        solid, ghost = (255, 128, 0, 255), (160, 160, 160, 90)
        for name, color in (("q", solid), ("q_d", ghost)):
            strip = rr.LineStrips3D.from_fields(radii=[0.03], colors=[color])
            rec.log(f"{ARM}/{name}/skeleton", strip, static=True)
            joints = rr.Points3D.from_fields(radii=[0.045] * n, colors=[color] * n)
            rec.log(f"{ARM}/{name}/joints", joints, static=True)
        axes = [(230, 0, 0), (0, 200, 0), (0, 80, 255)] * N_JOINTS
        frames = rr.Arrows3D.from_fields(colors=axes, radii=[0.004] * len(axes))
        rec.log(f"{ARM}/q/frames", frames, static=True)

    def send(self, rec: rr.RecordingStream, t: np.ndarray, q: np.ndarray, q_d: np.ndarray) -> None:
        """Log the ticks of t [s] (n,) that start a new 1/hz bin: the arm at q, the ghost at q_d
        (n, 7) [rad]."""
        idx, self._bin = decimate(t, self.hz, self._bin)
        if not len(idx):
            return
        n = len(idx)
        times = [rr.TimeColumn("t", duration=t[idx])]
        for name, qq in (("q", q[idx]), ("q_d", q_d[idx])):
            pts, origins, vectors = self.kinematics.points_and_frames(qq)
            strips = rr.LineStrips3D.columns(strips=list(pts))
            rec.send_columns(f"{ARM}/{name}/skeleton", indexes=times, columns=strips)
            joints = rr.Points3D.columns(positions=pts.reshape(-1, 3)).partition([pts.shape[1]] * n)
            rec.send_columns(f"{ARM}/{name}/joints", indexes=times, columns=joints)
            if name == "q":
                arrows = rr.Arrows3D.columns(
                    origins=origins.reshape(-1, 3), vectors=vectors.reshape(-1, 3)
                ).partition([origins.shape[1]] * n)
                rec.send_columns(f"{ARM}/q/frames", indexes=times, columns=arrows)
