"""sim_server.plant_model: the built model and its true parameters.

Oracle for the parameters: Pinocchio's CRBA/RNEA on a model parsed from the same MJCF whose link
inertias are replaced by ``true_parameters``; they must reproduce MuJoCo's mass matrix and bias.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from protocol.robot import LWR4PLUS_XML, N_JOINTS
from sim_server.plant_model import PARAMS_PER_LINK, PAYLOAD_BODY, build_model, true_parameters
from sim_server.scenarios import Friction, Payload, PlantConfig

FULL = PlantConfig(
    payload=Payload(),
    friction=Friction(viscous=(0.5, 0.5, 0.4, 0.4, 0.3, 0.2, 0.2), coulomb=0.3),
    armature=(0.3, 0.3, 0.2, 0.2, 0.1, 0.05, 0.05),
)


def _link(pi: np.ndarray, i: int) -> np.ndarray:
    """Link i's parameters (0-based) of a robot's ``pi``."""
    return pi.reshape(N_JOINTS, PARAMS_PER_LINK)[i]


def _pin_model(pi: np.ndarray) -> pin.Model:
    """Pinocchio model of the MJCF with link inertias replaced by ``pi`` (70,)."""
    model = pin.buildModelFromMJCF(str(LWR4PLUS_XML))
    assert model.nv == N_JOINTS
    for i in range(N_JOINTS):
        model.inertias[i + 1] = pin.Inertia.FromDynamicParameters(_link(pi, i))
    return model


def _mujoco_m_and_bias(model: mujoco.MjModel, q: np.ndarray, dq: np.ndarray):
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = q, dq
    mujoco.mj_forward(model, data)
    mass = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, mass)
    return mass, data.qfrc_bias.copy()


# --- model ----------------------------------------------------------------------------------


def test_build_model_sets_friction_armature_and_attaches_the_payload():
    cfg = FULL
    model = build_model(cfg)
    np.testing.assert_array_equal(model.dof_damping, cfg.friction.viscous)
    np.testing.assert_array_equal(model.dof_frictionloss, cfg.friction.coulomb)
    np.testing.assert_array_equal(model.dof_armature, cfg.armature)
    payload = model.body(PAYLOAD_BODY)
    assert model.body(payload.parentid[0]).name == "link7"
    assert payload.mass[0] == pytest.approx(1.37)
    geom = model.geom(model.body_geomadr[payload.id])
    assert (geom.contype[0], geom.conaffinity[0]) == (0, 0)
    # Uniform box of half-sizes 0.04: I = m (b^2 + c^2) / 3 about each axis.
    np.testing.assert_allclose(payload.inertia, [1.37 * 2 * 0.04**2 / 3] * 3, rtol=1e-12)


def test_true_parameters_without_payload_equal_the_mjcf_inertias():
    pi = true_parameters(build_model(PlantConfig()))
    assert pi.shape == (N_JOINTS * PARAMS_PER_LINK,)
    nominal = pin.buildModelFromMJCF(str(LWR4PLUS_XML))
    for i in range(N_JOINTS):
        np.testing.assert_allclose(
            _link(pi, i), nominal.inertias[i + 1].toDynamicParameters(), atol=1e-14
        )


def test_true_parameters_merge_the_payload_into_link7():
    bare = true_parameters(build_model(PlantConfig()))
    pi = true_parameters(build_model(PlantConfig(payload=Payload())))
    np.testing.assert_array_equal(pi[:60], bare[:60])
    m7, mc7 = pi[60], pi[61:64]
    assert m7 == pytest.approx(0.0698888 + 1.37)
    np.testing.assert_allclose(mc7, [0.0, 0.0, 0.0698888 * -0.00866882 + 1.37 * 0.05], atol=1e-12)
    # Izz about the link-7 origin: box's own Izz + link's Izz (payload centred on the z axis).
    assert pi[69] == pytest.approx(bare[69] + 1.37 * 2 * 0.04**2 / 3, rel=1e-12)


@pytest.mark.parametrize(
    "payload",
    [None, Payload(), Payload(mass=2.0, pos=(0.01, -0.02, 0.06), size=(0.03, 0.05, 0.02))],
    ids=["bare", "paper_payload", "offset_payload"],
)
def test_mass_matrix_and_bias_match_pinocchio_with_true_parameters(payload):
    model = build_model(PlantConfig(payload=payload))
    pm = _pin_model(true_parameters(model))
    pd = pm.createData()
    rng = np.random.default_rng(7)
    for _ in range(5):
        q, dq = rng.uniform(-2.0, 2.0, N_JOINTS), rng.uniform(-1.5, 1.5, N_JOINTS)
        mass, bias = _mujoco_m_and_bias(model, q, dq)
        mp = pin.crba(pm, pd, q)
        mp = np.triu(mp) + np.triu(mp, 1).T
        np.testing.assert_allclose(mass, mp, atol=1e-12)
        np.testing.assert_allclose(bias, pin.nonLinearEffects(pm, pd, q, dq), atol=1e-11)


def test_armature_adds_to_the_mass_matrix_diagonal():
    cfg = PlantConfig(armature=(0.3, 0.3, 0.2, 0.2, 0.1, 0.05, 0.05))
    q = np.array([0.3, -0.5, 0.2, 1.1, -0.4, 0.6, 0.1])
    with_arm, _ = _mujoco_m_and_bias(build_model(cfg), q, np.zeros(N_JOINTS))
    without, _ = _mujoco_m_and_bias(build_model(cfg.ideal()), q, np.zeros(N_JOINTS))
    np.testing.assert_allclose(with_arm - without, np.diag(cfg.armature), atol=1e-14)
