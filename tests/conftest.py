import numpy as np
import pytest

from emrm_drake import ArmSpec, SerpentineSpec

# The specs every kinematic/dynamic cross-check runs on (N = 1, 2, 3, 6 and the JPL arm).
SPECS = {
    "emrm1": ArmSpec(modules=1),
    "emrm2": ArmSpec(),
    "emrm3": ArmSpec(modules=3),
    "emrm6": ArmSpec(modules=6),
    "link": ArmSpec(modules=1, end_effector=None),
    "jpl": SerpentineSpec(),
}


@pytest.fixture
def rng():
    return np.random.default_rng(20121214)


def random_q(spec, rng, count):
    chain = spec.chain()
    return rng.uniform(chain.lower_limits, chain.upper_limits, size=(count, chain.num_dof))
