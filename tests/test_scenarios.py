"""sim_server.scenarios: config parsing and validation, the built model, its true parameters.

Oracle for the parameters: Pinocchio's CRBA/RNEA on a model parsed from the same MJCF whose link
inertias are replaced by ``true_parameters``; they must reproduce MuJoCo's mass matrix and bias.
"""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from protocol.robot import LWR4PLUS_XML, N_JOINTS
from sim_server.scenarios import (
    PAYLOAD_BODY,
    ConfigError,
    Friction,
    Impulse,
    Noise,
    Payload,
    PlantConfig,
    Push,
    build_model,
    true_parameters,
)

FULL = {
    "payload": {"mass": 1.37, "pos": [0.0, 0.0, 0.05], "size": [0.04, 0.04, 0.04]},
    "friction": {"viscous": [0.5, 0.5, 0.4, 0.4, 0.3, 0.2, 0.2], "coulomb": 0.3},
    "armature": [0.3, 0.3, 0.2, 0.2, 0.1, 0.05, 0.05],
    "noise": {"q_std": 1e-4, "dq_std": 1e-3},
    "impulses": [{"joint": 3, "t0": 1.0, "duration": 0.05, "torque": 10.0}],
    "pushes": [{"body": "link4", "t0": 2.0, "duration": 0.5, "force": [0, 30, 0]}],
}


def _pin_model(pi: np.ndarray) -> pin.Model:
    """Pinocchio model of the MJCF with link inertias replaced by ``pi`` (70,)."""
    model = pin.buildModelFromMJCF(str(LWR4PLUS_XML))
    assert model.nv == N_JOINTS
    for i in range(N_JOINTS):
        model.inertias[i + 1] = pin.Inertia.FromDynamicParameters(pi[10 * i : 10 * i + 10])
    return model


def _mujoco_m_and_bias(model: mujoco.MjModel, q: np.ndarray, dq: np.ndarray):
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = q, dq
    mujoco.mj_forward(model, data)
    mass = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, mass)
    return mass, data.qfrc_bias.copy()


# --- parsing --------------------------------------------------------------------------------


def test_from_dict_parses_the_full_plant_section():
    cfg = PlantConfig.from_dict(FULL)
    assert cfg.payload == Payload()
    assert cfg.friction.coulomb == (0.3,) * N_JOINTS  # scalar broadcast
    assert cfg.impulses == (Impulse(joint=3, t0=1.0, duration=0.05, torque=10.0),)
    assert cfg.pushes[0].profile == "half_sine"
    assert cfg.noise == Noise(q_std=1e-4, dq_std=1e-3)


def test_missing_keys_take_defaults_and_null_payload_is_bare_arm():
    assert PlantConfig.from_dict({}) == PlantConfig()
    assert PlantConfig.from_dict({"payload": None}).payload is None
    assert PlantConfig.from_dict({"payload": {}}).payload == Payload(1.37, (0, 0, 0.05))


def test_to_dict_round_trips_through_json():
    cfg = PlantConfig.from_dict(FULL)
    assert PlantConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


@pytest.mark.parametrize(
    ("plant", "message"),
    [
        ({"payload": {"mass": -1}}, "plant.payload.mass: must be > 0, got -1"),
        ({"payload": {"mas": 1}}, "plant.payload: unknown key(s) ['mas']"),
        ({"payload": {"size": [0.1, 0.0, 0.1]}}, "plant.payload.size[1]: must be > 0"),
        ({"payload": {"pos": [0, 0]}}, "plant.payload.pos: must be a list of 3 numbers"),
        ({"gravity": 1}, "plant: unknown key(s) ['gravity']"),
        ({"armature": [1, 2]}, "plant.armature: must be a list of 7 numbers"),
        ({"friction": {"viscous": [0] * 6 + [-1]}}, "plant.friction.viscous[6]: must be >= 0"),
        ({"noise": {"q_std": "big"}}, "plant.noise.q_std: must be a number, got 'big'"),
        ({"noise": {"dq_std": float("nan")}}, "plant.noise.dq_std: must be finite"),
        (
            {"impulses": [{"joint": 8, "t0": 0, "duration": 1, "torque": 1}]},
            "plant.impulses[0].joint: must be an integer in 1..7, got 8",
        ),
        (
            {"impulses": [{"joint": 1, "t0": 0, "duration": 0, "torque": 1}]},
            "plant.impulses[0].duration: must be > 0, got 0",
        ),
        (
            {"impulses": [{"joint": 1, "t0": 0}]},
            "plant.impulses[0]: missing key(s) ['duration', 'torque']",
        ),
        (
            {"pushes": [{"body": "link9", "t0": 0, "duration": 1, "force": [0, 0, 1]}]},
            "plant.pushes[0].body: must be one of",
        ),
        (
            {
                "pushes": [
                    {"body": "link4", "t0": 0, "duration": 1, "force": [0, 0, 1], "profile": "x"}
                ]
            },
            "plant.pushes[0].profile: must be one of ['half_sine', 'rect']",
        ),
        ({"pushes": {"body": "link4"}}, "plant.pushes: must be a list"),
    ],
)
def test_validation_error_names_the_field(plant, message):
    with pytest.raises(ValueError) as err:
        PlantConfig.from_dict(plant)
    assert message in str(err.value)


def test_direct_construction_validates_too():
    with pytest.raises(ConfigError, match=r"Payload\.mass: must be > 0, got -1"):
        Payload(mass=-1)
    with pytest.raises(ConfigError, match=r"Push\.force"):
        Push(body="link4", t0=0.0, duration=1.0, force=(1.0, 2.0))


def test_ideal_turns_off_friction_armature_noise_and_keeps_the_experiment():
    cfg = PlantConfig.from_dict(FULL)
    ideal = cfg.ideal()
    assert ideal.friction == Friction()
    assert ideal.armature == (0.0,) * N_JOINTS
    assert ideal.noise == Noise()
    assert (ideal.payload, ideal.impulses, ideal.pushes) == (cfg.payload, cfg.impulses, cfg.pushes)
    model = build_model(ideal)
    assert not model.dof_damping.any()
    assert not model.dof_frictionloss.any()
    assert not model.dof_armature.any()


# --- model ----------------------------------------------------------------------------------


def test_build_model_sets_friction_armature_and_attaches_the_payload():
    cfg = PlantConfig.from_dict(FULL)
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
    nominal = pin.buildModelFromMJCF(str(LWR4PLUS_XML))
    for i in range(N_JOINTS):
        np.testing.assert_allclose(
            pi[10 * i : 10 * i + 10], nominal.inertias[i + 1].toDynamicParameters(), atol=1e-14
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
