import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

from rcp_modules.keys import ACTION, ACTION_CHUNK
from rcp_modules.policy.execution import TemporalEnsembleActor, chunk_executor, ensemble_weights


class ScriptedChunks(TensorDictModuleBase):
    """Chunk t is ``[10(t+1), 10(t+1)+1, ...]`` in every action dimension (per env offset)."""

    def __init__(self, horizon: int) -> None:
        super().__init__()
        self.in_keys, self.out_keys = ["obs"], [ACTION_CHUNK]
        self.horizon, self.calls = horizon, 0

    def forward(self, td):
        self.calls += 1
        base = 10.0 * self.calls + torch.arange(self.horizon, dtype=torch.float32)  # [H]
        offset = td["obs"][..., :1]  # [*B, 1]
        td[ACTION_CHUNK] = (base + offset).unsqueeze(-1).expand(*offset.shape[:-1], self.horizon, 2)
        return td


def test_hand_computed_example():
    m = 0.5
    actor = TemporalEnsembleActor(ScriptedChunks(3), decay=m)
    w1, w2 = math.exp(-m), math.exp(-2 * m)
    expected = [
        10.0,  # only chunk 1's first action
        (11 + 20 * w1) / (1 + w1),  # chunk 1 (oldest, weight 1), chunk 2
        (12 + 21 * w1 + 30 * w2) / (1 + w1 + w2),
        (22 + 31 * w1 + 40 * w2) / (1 + w1 + w2),  # chunk 1 has run out
    ]
    for value in expected:
        out = actor(TensorDict({"obs": torch.zeros(1)}, []))
        assert out[ACTION].shape == (2,)
        assert out[ACTION][0].item() == pytest.approx(value, rel=1e-6)


def test_weights_favour_the_oldest():
    w = ensemble_weights(4, 0.01)
    assert w.sum().item() == pytest.approx(1.0)
    assert (w[:-1] > w[1:]).all()


def test_the_default_decay_keeps_the_newest_predictions_weight_for_every_horizon():
    from rcp_modules.train.acting import DECAY_TIMES_HORIZON, EvalConfig, ensemble_decay

    assert ensemble_decay(None, 16) == 0.1  # exactly: the report grid's records say 0.1
    assert (ensemble_decay(None, 64), ensemble_decay(None, 100)) == (0.025, 0.016)
    assert ensemble_decay(0.3, 64) == 0.3 and EvalConfig(decay=0.0).decay_for(64) == 0.0
    for horizon in (16, 32, 64, 100):  # the ensemble's weights span e^-1.6 for every H
        assert EvalConfig().decay_for(horizon) * horizon == pytest.approx(DECAY_TIMES_HORIZON)
    with pytest.raises(ValueError, match=r"eval\.decay must be null or >= 0"):
        EvalConfig(decay=-0.1)


def test_a_scripts_decay_option_is_the_runs_the_recipes_now_or_a_number():
    import argparse

    from rcp_modules.train.acting import RUN_DECAY, chosen_decay, decay_argument

    run, null, fixed = (decay_argument(t) for t in ("run", "null", "0.05"))
    assert chosen_decay(run, 0.1, 64) == 0.1  # a run configured before eval.decay=null
    assert chosen_decay(run, None, 64) == 0.025  # a run configured with null
    assert chosen_decay(null, 0.1, 64) == 0.025 and chosen_decay(fixed, 0.1, 64) == 0.05
    assert run == RUN_DECAY
    for bad in ("-1", "nan", "fast"):
        with pytest.raises(argparse.ArgumentTypeError, match="'run', 'null' or a decay >= 0"):
            decay_argument(bad)


def test_reset_on_is_init_per_env():
    actor = TemporalEnsembleActor(ScriptedChunks(4), decay=0.0)
    obs = torch.tensor([[0.0], [100.0]])
    actor(TensorDict({"obs": obs, "is_init": torch.tensor([[True], [True]])}, [2]))
    out = actor(TensorDict({"obs": obs, "is_init": torch.tensor([[False], [True]])}, [2]))
    # env 0 averages chunk 1 step 1 (11) and chunk 2 step 0 (20); env 1 restarted: chunk 2 only
    torch.testing.assert_close(out[ACTION][:, 0], torch.tensor([15.5, 120.0]))


def test_chunk_executor_replays_the_chunk():
    executor = chunk_executor(ScriptedChunks(4), horizon=4)
    td = TensorDict({"obs": torch.zeros(1, 1), "is_init": torch.tensor([[True]])}, [1])
    actions = []
    for _ in range(5):
        td = executor(td)  # the wrapper keeps its cache in the tensordict, as in a rollout
        actions.append(td[ACTION][0, 0].item())
        td["is_init"] = torch.tensor([[False]])
    assert actions == [10.0, 11.0, 12.0, 13.0, 20.0]


@pytest.mark.parametrize(
    ("replan_every", "expected"), [(None, [10, 11, 12, 13, 20]), (2, [10, 11, 20, 21, 30])]
)
def test_chunk_executor_unbatched_env(replan_every, expected):
    """A single env's tensordict has no batch dimension (TorchRL's wrapper alone fails there)."""
    executor = chunk_executor(ScriptedChunks(4), horizon=4, replan_every=replan_every)
    td = TensorDict({"obs": torch.zeros(1), "is_init": torch.tensor([True])}, [])
    actions = []
    for _ in range(5):
        td = executor(td)
        assert td[ACTION].shape == (2,) and td.batch_size == ()
        actions.append(td[ACTION][0].item())
        td["is_init"] = torch.tensor([False])
    assert actions == expected


def test_run_episodes_saves_videos_of_camera_frames(tmp_path):
    import imageio.v2 as imageio
    from tensordict.nn import TensorDictModule

    from rcp_modules.envs import RobosuiteEnv
    from rcp_modules.keys import ANCHOR
    from rcp_modules.train.evaluation import run_episodes

    hold = TensorDictModule(
        lambda anchor: anchor.unsqueeze(-2).expand(4, -1), in_keys=[ANCHOR], out_keys=[ACTION_CHUNK]
    )
    episodes = run_episodes(
        lambda: RobosuiteEnv("Lift", cameras=["agentview"], image_size=32, horizon=5),
        lambda: TemporalEnsembleActor(hold),
        seeds=[1_000_000, 1_000_001],
        progress=False,
        video_dir=tmp_path,
        video_episodes=1,
    )
    assert [(e.success, e.length, e.max_reward) for e in episodes] == [(False, 5, 0.0)] * 2
    assert [p.name for p in tmp_path.iterdir()] == ["episode_1000000.mp4"]
    frames = imageio.mimread(tmp_path / "episode_1000000.mp4")
    assert len(frames) == 6 and frames[0].shape == (32, 32, 3)


def test_evaluation_counts_an_unstable_episode_as_failed_and_goes_on(caplog, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warnings to ./MUJOCO_LOG.TXT
    from rcp_modules.envs import RobosuiteEnv
    from rcp_modules.keys import ANCHOR
    from rcp_modules.train.evaluation import run_episodes

    envs = []

    def make_env():
        envs.append(RobosuiteEnv("Lift", horizon=10))
        return envs[-1]

    class HoldThenBreak(TensorDictModuleBase):
        """Holds the current joints; on its third call blows up the simulation."""

        def __init__(self):
            super().__init__()
            self.in_keys, self.out_keys, self.calls = [ANCHOR], [ACTION], 0

        def forward(self, td):
            self.calls += 1
            if self.calls == 3:
                envs[0].robosuite_env.sim.data.qvel[:] = 1e12
            td[ACTION] = td[ANCHOR]
            return td

    with caplog.at_level("WARNING", logger="rcp_modules.envs.robosuite_env"):
        episodes = run_episodes(
            make_env, HoldThenBreak, seeds=[1_000_000, 1_000_001], progress=False
        )
    assert [(e.success, e.length) for e in episodes] == [(False, 3), (False, 10)]
    assert "became unstable" in caplog.text


@pytest.mark.slow  # 24-34 s; the recipe's end-to-end test evaluates in 2 workers by default
def test_evaluation_workers_run_the_episodes_of_one_process(tmp_path):
    """Two workers taking seeds as they free up: the same episodes, videos of the first seeds."""
    import imageio.v2 as imageio

    from rcp_modules.policy.presets import preset
    from rcp_modules.train.acting import EvalConfig
    from rcp_modules.train.evaluation import evaluate_policy
    from rcp_modules.train.spec import PolicySpec

    model = preset("small", embed_dim=32, num_heads=4, num_blocks=1, encoder_layers=1)
    spec = PolicySpec(
        model=model.to_dict(),
        action_dim=8,
        state={"robot0_eef_pos": 3},
        cameras={"agentview_image": [32, 32]},
    )
    torch.manual_seed(0)
    weights = spec.build().state_dict()
    env_kwargs = {
        "task": "Lift",
        "cameras": ["agentview"],
        "image_size": 32,
        "horizon": 4,
        "reward_shaping": True,
    }
    results, videos = {}, {}
    for workers in (1, 2):
        config = EvalConfig(episodes=3, workers=workers, video=True, video_episodes=2)
        out = tmp_path / f"workers{workers}"
        results[workers] = evaluate_policy(
            spec.to_dict(), weights, env_kwargs, config, progress=False, video_dir=out
        )
        assert sorted(p.name for p in out.iterdir()) == [
            "episode_1000000.mp4",
            "episode_1000001.mp4",
        ]
        videos[workers] = [np.stack(imageio.mimread(p)) for p in sorted(out.iterdir())]
    assert results[1].seeds == results[2].seeds == [1_000_000, 1_000_001, 1_000_002]
    assert results[1].lengths == results[2].lengths == [4, 4, 4]
    # Lift's shaped reward pays for reaching, so even a failed episode's maximum is above 0
    assert results[1].max_rewards == pytest.approx(results[2].max_rewards)
    assert all(0.0 < r < 1.0 for r in results[1].max_rewards)
    assert results[1].mean_max_reward == pytest.approx(sum(results[1].max_rewards) / 3)
    assert not np.array_equal(videos[1][0], videos[1][1])  # the seeds start apart
    for one, two in zip(videos[1], videos[2], strict=True):
        assert np.abs(one.astype(int) - two.astype(int)).max() <= 2


def test_merged_results_keep_each_seeds_episode_in_seed_order():
    """Per-rank results (disjoint seeds, any order) merge into one, each episode with its seed."""
    from rcp_modules.train.outcomes import EpisodeOutcome, EvalResult, merge_results

    odd = EvalResult.from_episodes(
        [3, 1], [EpisodeOutcome(True, 5, 1.0), EpisodeOutcome(False, 9, 0.25)]
    )
    even = EvalResult.from_episodes([2], [EpisodeOutcome(False, 7, 0.5)])
    merged = merge_results([odd, even], [1, 2, 3])
    assert merged.episodes() == [
        EpisodeOutcome(False, 9, 0.25),
        EpisodeOutcome(False, 7, 0.5),
        EpisodeOutcome(True, 5, 1.0),
    ]
    assert (merged.success_rate, merged.mean_episode_length) == (pytest.approx(1 / 3), 7.0)
    assert merged.mean_max_reward == pytest.approx(0.5833, abs=1e-4)
    with pytest.raises(ValueError, match=r"no result for evaluation seeds \[4\]"):
        merge_results([odd, even], [1, 2, 3, 4])
