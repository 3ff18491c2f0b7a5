"""Shared fixtures: every Warp device present, and the shipped scenes."""

import os

import numpy as np
import pytest

import afm
from afm.device import available_devices

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENES = os.path.join(ROOT, "scenes")


def pytest_generate_tests(metafunc):
    if "device" in metafunc.fixturenames:
        metafunc.parametrize("device", available_devices())


@pytest.fixture(scope="session")
def table1():
    return afm.load_scene(os.path.join(SCENES, "table1.toml"))


@pytest.fixture(scope="session")
def table2():
    return afm.load_scene(os.path.join(SCENES, "table2.toml"))


@pytest.fixture
def rng(request):
    # fresh random inputs on every run, reported on failure; AFM_TEST_SEED=<seed> replays one
    fixed = os.environ.get("AFM_TEST_SEED")
    seed = int(fixed) if fixed else int.from_bytes(os.urandom(4), "little")
    request.node.user_properties.append(("seed", seed))
    print(f"random seed {seed}")
    return np.random.default_rng(seed)
