"""The simulated robot of a scenario: ``build_model`` compiles the LWR IV+ MJCF with the
scenario's payload (added with ``MjSpec``), armature and joint friction; ``true_parameters`` reads
the plant's inertial parameters back out of MuJoCo.
"""

from __future__ import annotations

import mujoco
import numpy as np

from protocol.robot import FLANGE_BODY, JOINT_NAMES, LINK_NAMES, LWR4PLUS_XML, N_JOINTS
from sim_server.scenarios import PlantConfig

PAYLOAD_BODY = "payload"
PARAMS_PER_LINK = 10  # inertial parameters of one link; a robot has N_JOINTS * PARAMS_PER_LINK


def build_model(cfg: PlantConfig) -> mujoco.MjModel:
    """Compile the LWR IV+ MJCF with the scenario's payload, armature and joint friction."""
    spec = mujoco.MjSpec.from_file(str(LWR4PLUS_XML))
    if cfg.payload is not None:
        p = cfg.payload
        body = spec.body(FLANGE_BODY).add_body(
            name=PAYLOAD_BODY,
            pos=list(p.pos),
            mass=p.mass,
            ipos=[0.0, 0.0, 0.0],  # uniform box: COM at its centre
            iquat=[1.0, 0.0, 0.0, 0.0],
            inertia=list(p.inertia),
            explicitinertial=True,
        )
        body.add_geom(
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(p.size),
            contype=0,
            conaffinity=0,
            density=0.0,  # the inertial above is the payload's only mass
            rgba=[0.2, 0.6, 0.9, 1.0],
        )
    for i, name in enumerate(JOINT_NAMES):
        j = spec.joint(name)
        j.armature = cfg.armature[i]
        j.damping = [cfg.friction.viscous[i], 0.0, 0.0]  # [linear, polynomial terms] in MuJoCo 4
        j.frictionloss = cfg.friction.coulomb[i]
    return spec.compile()


def _quat_mat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z)."""
    r = np.empty(9)
    mujoco.mju_quat2Mat(r, np.asarray(q, dtype=float))
    return r.reshape(3, 3)


def _moving_links(model: mujoco.MjModel) -> list[int]:
    """Body ids of the moving links, base to flange (one 1-dof joint each)."""
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in LINK_NAMES]
    if min(ids) < 0 or any(model.body_jntnum[b] != 1 for b in ids):
        raise ValueError(f"model must have bodies {LINK_NAMES} with one joint each")
    return ids


def true_parameters(model: mujoco.MjModel) -> np.ndarray:
    """The plant's inertial parameters, (70,) = 7 links x [m, m c_x, m c_y, m c_z, Ixx, Ixy, Iyy,
    Ixz, Iyz, Izz] (Pinocchio's order), first moment and inertia about the link's body-frame
    origin in the body frame. Jointless descendants (the payload) are merged into their link.
    """
    links = _moving_links(model)
    out = np.zeros((N_JOINTS, PARAMS_PER_LINK))
    # Pose of every body in its owning link's frame: (link index, R, p), walking down the tree.
    owner: dict[int, tuple[int, np.ndarray, np.ndarray]] = {
        b: (i, np.eye(3), np.zeros(3)) for i, b in enumerate(links)
    }
    for b in range(1, model.nbody):  # parents precede children in MuJoCo's body order
        par = int(model.body_parentid[b])
        if b in owner or par not in owner:
            continue
        if model.body_jntnum[b] != 0:
            raise ValueError(f"body {b} has joints but is not one of {LINK_NAMES}")
        i, R_par, p_par = owner[par]
        owner[b] = (
            i,
            R_par @ _quat_mat(model.body_quat[b]),
            p_par + R_par @ model.body_pos[b],
        )
    for b, (i, R_b, p_b) in owner.items():
        m = float(model.body_mass[b])
        c = p_b + R_b @ model.body_ipos[b]  # COM in the link frame
        R = R_b @ _quat_mat(model.body_iquat[b])  # principal axes in the link frame
        # Steiner: I_origin = R diag(I) R^T + m (|c|^2 1 - c c^T)
        inertia = R @ np.diag(model.body_inertia[b]) @ R.T + m * (
            c @ c * np.eye(3) - np.outer(c, c)
        )
        out[i] += [
            m,
            *(m * c),
            inertia[0, 0],
            inertia[0, 1],
            inertia[1, 1],
            inertia[0, 2],
            inertia[1, 2],
            inertia[2, 2],
        ]
    return out.reshape(-1)
