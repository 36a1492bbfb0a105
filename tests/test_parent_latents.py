"""The null-latent acting option (``eval.parent_latents=false``): for a policy trained with
``train.segment_ratio=1.0`` every cascade level reads the null latent, the one segment mode
trains with, instead of the latents of an aggregator that never received a gradient."""

import pytest
import torch

from rcp_modules.deploy.onnx_export import random_observations
from rcp_modules.experiments.grid_report import acting, recorded_evaluation
from rcp_modules.train.acting import (
    EvalConfig,
    apply_acting_options,
    check_acting_options,
    evaluation_settings,
)
from rcp_modules.train.trainer import TrainConfig
from tests.helpers import RECIPE_CONFIGS, tiny_policy
from tests.test_act import tiny_act


def chunk(policy, inputs) -> torch.Tensor:
    with torch.no_grad():
        return policy(*inputs)


def scramble_aggregator(policy) -> None:
    generator = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for parameter in policy.aggregator.parameters():
            parameter.copy_(torch.randn(parameter.shape, generator=generator))


@pytest.mark.parametrize("depth", [2, 3])
def test_null_parent_latents_make_the_chunk_independent_of_the_aggregator(depth):
    policy = tiny_policy(depth=depth).eval()
    inputs = random_observations(policy, 4, torch.Generator().manual_seed(0))
    aggregated = chunk(policy, inputs)
    policy.parent_latents = False
    null = chunk(policy, inputs)
    assert not torch.allclose(aggregated, null, atol=1e-5)  # the latents reach the children
    scramble_aggregator(policy)
    assert torch.equal(chunk(policy, inputs), null)
    policy.parent_latents = True
    assert not torch.allclose(chunk(policy, inputs), aggregated, atol=1e-5)


def test_null_parent_latents_refine_every_level_with_the_null_token():
    """The unrolled levels equal refinements whose latents are ``None`` at every level."""
    policy = tiny_policy(depth=3).eval()
    policy.parent_latents = False
    memory, anchor, _ = policy.prepare(*random_observations(policy, 2))
    with torch.no_grad():
        levels = policy.unroll(memory, anchor)
        memory_kv = policy.generator.project_memory(memory)
        starts = ends = anchor.unsqueeze(1)
        end_is_open = policy.tree.end_is_open(0)
        for level, unrolled in enumerate(levels):
            waypoints, latents = policy.refine(
                memory_kv, level, starts, ends, end_is_open, None, aggregate=False
            )
            assert latents is None and torch.equal(waypoints, unrolled)
            if level + 1 < len(levels):
                starts, ends, end_is_open = policy.tree.children(level, waypoints, ends)


def test_the_acting_option_is_recorded_only_away_from_its_default():
    """Records written before the option existed acted with parent latents, as the default."""
    default = evaluation_settings(EvalConfig())
    assert (
        "parent_latents" not in default and "parent_latents" not in RECIPE_CONFIGS.evaluation_for()
    )
    null = RECIPE_CONFIGS.evaluation_for(["eval.parent_latents=false"])
    assert null == {**RECIPE_CONFIGS.evaluation_for(), "parent_latents": False}
    assert evaluation_settings(EvalConfig(parent_latents=False)) == {
        **default,
        "parent_latents": False,
    }
    legacy = {"execution": "ensemble", "success": [True], "command": "python ..."}
    assert recorded_evaluation(legacy) != null
    assert acting(null).endswith(", null parent latents")
    assert "latent" not in acting(RECIPE_CONFIGS.evaluation_for())


def test_apply_acting_options_sets_rcp_and_refuses_act():
    policy = apply_acting_options(tiny_policy(), EvalConfig(parent_latents=False))
    assert policy.parent_latents is False
    assert apply_acting_options(tiny_act(), EvalConfig()) is not None
    with pytest.raises(ValueError, match=r"eval\.parent_latents=false is an option of RCP"):
        apply_acting_options(tiny_act(), EvalConfig(parent_latents=False))


def test_segment_mode_only_warns_unless_rcp_acts_with_null_latents(recwarn):
    with pytest.warns(UserWarning, match=r"eval\.parent_latents=false gives them the null token"):
        check_acting_options("rcp", EvalConfig(), train=TrainConfig(segment_ratio=1.0))
    check_acting_options(
        "rcp", EvalConfig(parent_latents=False), train=TrainConfig(segment_ratio=1.0)
    )
    check_acting_options("rcp", EvalConfig(), train=TrainConfig(segment_ratio=0.8))
    check_acting_options("rcp", EvalConfig())
    check_acting_options("act", EvalConfig(), train=TrainConfig(segment_ratio=1.0))
    assert not recwarn.list
    with pytest.raises(ValueError, match=r"not 'act'"):
        check_acting_options("act", EvalConfig(parent_latents=False))
