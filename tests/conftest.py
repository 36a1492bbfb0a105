import pytest
import torch

from rcp_modules.policy.cascade import CascadeActor, RecursiveCascadePolicy
from tests.helpers import tiny_policy


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


@pytest.fixture
def policy() -> RecursiveCascadePolicy:
    return tiny_policy().eval()


@pytest.fixture
def actor(policy) -> CascadeActor:
    return CascadeActor(policy)
