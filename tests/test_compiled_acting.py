"""``eval.compile=true``: the torch policy compiled by inductor acts as the eager one."""

import pytest
import torch

from rcp_modules.keys import ACTION
from rcp_modules.train.acting import EvalConfig, make_chunk_actor
from rcp_modules.train.spec import PolicySpec
from tests.helpers import ACTION_DIM, observation_batch, tiny_policy


def test_compile_is_an_option_of_the_torch_backend_only():
    with pytest.raises(
        ValueError, match=r"eval\.compile=true compiles the torch policy, not 'onnx'"
    ):
        EvalConfig(compile=True, backend="onnx")


@pytest.mark.slow  # inductor compiles a C++ kernel per fused region: 30-90 s on one core
def test_the_compiled_actor_acts_as_the_eager_one():
    torch.manual_seed(0)
    policy = tiny_policy()
    spec = PolicySpec(
        model=policy.config.to_dict(), action_dim=ACTION_DIM, state={"object-state": 10},
        cameras={}, policy="rcp",
    )  # fmt: skip
    actors = [
        make_chunk_actor(spec.to_dict(), policy.state_dict(), EvalConfig(compile=c), None, 1)
        for c in (False, True)
    ]
    compiled_modules = [m for m in actors[1].modules() if m._compiled_call_impl is not None]
    assert [type(m).__name__ for m in compiled_modules] == ["RecursiveCascadePolicy"]
    batch = observation_batch(1)
    for _ in range(3):  # temporal ensembling: each call also reads the chunks before it
        eager, compiled = (actor(batch.clone())[ACTION] for actor in actors)
        torch.testing.assert_close(compiled, eager, atol=1e-5, rtol=0)
