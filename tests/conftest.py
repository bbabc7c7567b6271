"""Shared fixtures: the nominal model and a seeded random generator."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import settings

from daemon.control.model import NominalModel

settings.register_profile("eava", derandomize=True, deadline=None, max_examples=60)
settings.load_profile("eava")


@pytest.fixture(scope="session")
def nominal() -> NominalModel:
    return NominalModel()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
