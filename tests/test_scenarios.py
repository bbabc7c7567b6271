"""sim_server.scenarios: config parsing and validation (the built model: test_plant_model.py)."""

from __future__ import annotations

import json
import pickle

import pytest

from daemon.errors import ConfigError as DaemonConfigError
from protocol.errors import ConfigError
from protocol.robot import N_JOINTS
from sim_server.plant_model import build_model
from sim_server.scenarios import Friction, Impulse, Noise, Payload, PlantConfig, Push

FULL = {
    "payload": {"mass": 1.37, "pos": [0.0, 0.0, 0.05], "size": [0.04, 0.04, 0.04]},
    "friction": {"viscous": [0.5, 0.5, 0.4, 0.4, 0.3, 0.2, 0.2], "coulomb": 0.3},
    "armature": [0.3, 0.3, 0.2, 0.2, 0.1, 0.05, 0.05],
    "noise": {"q_std": 1e-4, "dq_std": 1e-3},
    "impulses": [{"joint": 3, "t0": 1.0, "duration": 0.05, "torque": 10.0}],
    "pushes": [{"body": "link4", "t0": 2.0, "duration": 0.5, "force": [0, 30, 0]}],
}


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
        ({"payload": {"mass": -1}}, "'plant.payload.mass': must be > 0, got -1"),
        ({"payload": {"mas": 1}}, "'plant.payload': unknown key(s) ['mas']"),
        ({"payload": {"size": [0.1, 0.0, 0.1]}}, "'plant.payload.size[1]': must be > 0"),
        ({"payload": {"pos": [0, 0]}}, "'plant.payload.pos': must be a list of 3 numbers"),
        ({"gravity": 1}, "'plant': unknown key(s) ['gravity']"),
        ({"armature": [1, 2]}, "'plant.armature': must be a list of 7 numbers"),
        ({"friction": {"viscous": [0] * 6 + [-1]}}, "'plant.friction.viscous[6]': must be >= 0"),
        ({"noise": {"q_std": "big"}}, "'plant.noise.q_std': must be a number, got 'big'"),
        ({"noise": {"dq_std": float("nan")}}, "'plant.noise.dq_std': must be finite"),
        (
            {"impulses": [{"joint": 8, "t0": 0, "duration": 1, "torque": 1}]},
            "'plant.impulses[0].joint': must be an integer in 1..7, got 8",
        ),
        (
            {"impulses": [{"joint": 1, "t0": 0, "duration": 0, "torque": 1}]},
            "'plant.impulses[0].duration': must be > 0, got 0",
        ),
        (
            {"impulses": [{"joint": 1, "t0": 0}]},
            "'plant.impulses[0]': missing key(s) ['duration', 'torque']",
        ),
        (
            {"pushes": [{"body": "link9", "t0": 0, "duration": 1, "force": [0, 0, 1]}]},
            "'plant.pushes[0].body': must be one of",
        ),
        (
            {
                "pushes": [
                    {"body": "link4", "t0": 0, "duration": 1, "force": [0, 0, 1], "profile": "x"}
                ]
            },
            "'plant.pushes[0].profile': must be one of ['half_sine', 'rect']",
        ),
        ({"pushes": {"body": "link4"}}, "'plant.pushes': must be a list"),
    ],
)
def test_validation_error_names_the_field(plant, message):
    with pytest.raises(ValueError) as err:
        PlantConfig.from_dict(plant)
    assert "config field " + message in str(err.value)


def test_direct_construction_validates_too():
    with pytest.raises(ConfigError, match=r"'Payload\.mass': must be > 0, got -1"):
        Payload(mass=-1)
    with pytest.raises(ConfigError, match=r"Push\.force"):
        Push(body="link4", t0=0.0, duration=1.0, force=(1.0, 2.0))


def test_config_error_is_the_daemons_and_pickles():
    with pytest.raises(DaemonConfigError) as err:
        PlantConfig.from_dict({"noise": {"q_std": -1}})
    e = pickle.loads(pickle.dumps(err.value))
    assert (e.field, e.reason) == ("plant.noise.q_std", "must be >= 0, got -1")
    assert str(e) == "config field 'plant.noise.q_std': must be >= 0, got -1"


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
