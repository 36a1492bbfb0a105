"""The recipe's steps, each on its own: the plan (config resolved and checked), the demos' windows,
and the results record (``results.json``'s content and the printed line)."""

import pytest
from hydra import compose, initialize_config_dir

from rcp_modules.baselines.act import ACTConfig
from rcp_modules.keys import ACTION_CHUNK, OBSERVATION
from rcp_modules.policy.presets import RCPConfig
from rcp_modules.train.outcomes import EpisodeOutcome, EvalResult
from rcp_modules.train.recipe import load_demos, plan_run
from rcp_modules.train.results import RunResults
from tests.helpers import ROOT, episode, write

RESULTS_KEYS = [
    "success_rate", "ci95_low", "ci95_high", "n_episodes", "mean_episode_length",
    "mean_max_reward", "train_steps", "train_wall_s", "eval_wall_s", "env", "obs", "policy",
    "model", "execution", "evaluation", "training", "backend", "quantize", "world_size",
    "global_batch_size", "demos", "n_train_windows", "episodes",
]  # fmt: skip
"""``results.json``'s entries, in the order the recipe has always written them."""


def config(recipe: str = "bc_rcp", *overrides: str):
    with initialize_config_dir(str(ROOT / "recipes" / "config"), version_base=None):
        return compose(recipe, list(overrides))


def test_the_plan_resolves_the_family_and_its_configs_before_any_work():
    plan = plan_run(config("bc_rcp", "model.horizon=32", "eval.execution=receding"))
    assert plan.family.name == "rcp" and isinstance(plan.model, RCPConfig)
    assert plan.model.horizon == 32 and plan.evaluation.decay == 0.05  # 1.6 / 32
    assert plan.evaluation.execution == "receding" and plan.train.steps == 3000
    assert "eval" not in plan.training and plan.training["model"]["horizon"] == 32
    act = plan_run(config("bc_act"))
    assert act.family.name == "act" and isinstance(act.model, ACTConfig)


def test_the_plan_refuses_settings_that_do_not_go_together():
    assert plan_run(config("bc_act", "eval.backend=onnx")).evaluation.backend == "onnx"
    assert plan_run(config("bc_diffusion", "eval.backend=onnx")).evaluation.backend == "onnx"
    with pytest.raises(ValueError, match=r"eval\.quantize=int8: Diffusion Policy's graph is"):
        plan_run(config("bc_diffusion", "eval.backend=onnx", "eval.quantize=int8"))
    with pytest.raises(ValueError, match=r"eval\.sampler=\"ddim\" is an option of DP policies"):
        plan_run(config("bc_rcp", "+eval.sampler=ddim"))
    with pytest.raises(ValueError, match=r"eval\.inference_steps=10: .* DDPM runs every"):
        plan_run(config("bc_diffusion", "eval.sampler=ddpm", "eval.inference_steps=10"))
    with pytest.raises(ValueError, match=r"eval\.episodes=2 is fewer than the 4 processes"):
        plan_run(config("bc_rcp", "eval.episodes=2"), world_size=4)
    with pytest.warns(UserWarning, match=r"train\.segment_ratio=1\.0 trains segment mode only"):
        plan_run(config("bc_rcp", "train.segment_ratio=1.0"))


def test_the_demos_step_gives_windows_of_the_models_horizon_and_their_spec(tmp_path):
    path = write(tmp_path / "demos.hdf5", [episode(12, image=False, seed=i) for i in range(4)])
    plan = plan_run(config("bc_rcp", "model.horizon=8", "env.proprio_keys=[robot0_joint_pos]"))
    demos = load_demos(plan, path)
    assert demos.train[ACTION_CHUNK].shape[1:] == (8, 8) and demos.valid is not None
    assert len(demos.train) == 3 * 12 and len(demos.valid) == 12
    assert demos.spec.state == {"robot0_joint_pos": 7, "object-state": 10}
    assert "anchor" in demos.train[OBSERVATION].keys()  # RCP reads it on its own


def test_the_results_record_keeps_results_json_as_it_was():
    result = EvalResult.from_episodes(
        [1_000_000, 1_000_001], [EpisodeOutcome(True, 80, 1.0), EpisodeOutcome(False, 300, 0.4)]
    )
    fields = {key: None for key in RESULTS_KEYS}
    results = RunResults(
        **{
            **fields,
            **{k: getattr(result, k) for k in RESULTS_KEYS[:6]},
            "train_steps": 10, "train_wall_s": 3.0, "eval_wall_s": 2.0, "env": "Lift",
            "obs": "state", "policy": "rcp", "model": "small", "backend": "torch",
            "evaluation": {"reward_shaping": True},
            "episodes": {"success": result.successes},
        }
    )  # fmt: skip
    assert list(results.to_dict()) == RESULTS_KEYS  # no "onnx" entry for a torch run
    assert results.summary() == (
        "Lift obs=state policy=rcp model=small backend=torch: success 50% (1/2, 95% CI "
        "[0.09, 0.91]), mean episode length 190.0, mean max shaped reward 0.700; 10 steps in "
        "3 s, evaluation 2 s"
    )
    onnx = RunResults(**{**results.to_dict(), "onnx": {"max_abs_err": 1e-6}})
    assert list(onnx.to_dict()) == [*RESULTS_KEYS, "onnx"]


def test_the_demos_step_gives_a_family_the_observation_history_it_reads(tmp_path):
    from rcp_modules.baselines.diffusion import DP

    path = write(tmp_path / "demos.hdf5", [episode(20, image=False, seed=i) for i in range(4)])
    plan = plan_run(config("bc_diffusion", "env.proprio_keys=[robot0_joint_pos]"))
    assert plan.family is DP and plan.family.observation_steps(plan.model) == 2
    demos = load_demos(plan, path)
    assert demos.train[ACTION_CHUNK].shape[1:] == (16, 8)  # from the older observed step
    assert demos.spec.state == {"robot0_joint_pos": 14, "object-state": 20, "anchor": 16}
    assert demos.spec.policy == "dp"
