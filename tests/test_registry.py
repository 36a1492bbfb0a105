"""A fourth policy family plugs in with no edit outside this file: one registry entry, and the
spec, trainer, checkpoint, acting options, recipe and grid all take it."""

import json
from dataclasses import asdict, dataclass
from typing import ClassVar

import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict
from torch import nn

from rcp_modules.baselines.registry import FAMILIES, family, family_of, policy_names
from rcp_modules.experiments.cells import Cell, cells
from rcp_modules.keys import ACTION, ACTION_CHUNK, ACTION_IS_PAD, OBSERVATION, observation_key
from rcp_modules.policy.cascade import ChunkActor
from rcp_modules.policy.family import PolicyFamily
from rcp_modules.policy.normalize import ZScore, set_stats
from rcp_modules.policy.presets import from_preset
from rcp_modules.train.acting import EvalConfig, check_acting_options, make_chunk_actor
from rcp_modules.train.recipe import run
from rcp_modules.train.run_config import model_config, policy_family, policy_observations
from rcp_modules.train.spec import PolicySpec, fit_normalization, load_policy, make_actor
from rcp_modules.train.trainer import TrainConfig, Trainer
from tests.helpers import RECIPE_CONFIGS, ROOT
from tests.test_recipe import SHORT_RUN


@dataclass(frozen=True)
class ToyConfig:
    policy: ClassVar[str] = "toy"

    horizon: int = 4
    hidden: int = 16

    def to_dict(self) -> dict:
        return asdict(self)


def toy_preset(name: str, **overrides) -> ToyConfig:
    return from_preset(ToyConfig, {"small": {}}, name, overrides, "toy preset")


class ToyPolicy(nn.Module):
    """Z-scored state in, ``horizon`` raw actions out, through one hidden layer."""

    def __init__(self, config: ToyConfig, action_dim: int, state_shapes: dict, cameras: dict):
        super().__init__()
        self.config, self.action_dim, self.state_shapes = config, action_dim, dict(state_shapes)
        self.state_normalizers = nn.ModuleList(ZScore(d) for d in self.state_shapes.values())
        self.action_normalizer = ZScore(action_dim)
        self.net = nn.Sequential(
            nn.Linear(sum(self.state_shapes.values()), config.hidden),
            nn.ReLU(),
            nn.Linear(config.hidden, config.horizon * action_dim),
        )

    in_keys = property(lambda self: list(self.state_shapes))
    horizon = property(lambda self: self.config.horizon)

    def input_shapes(self) -> dict:
        return {key: ((dim,), torch.float32) for key, dim in self.state_shapes.items()}

    @property
    def normalizers(self) -> dict:
        return {
            ACTION: self.action_normalizer,
            **dict(zip(self.state_shapes, self.state_normalizers, strict=True)),
        }

    def set_stats(self, stats) -> None:
        set_stats(self.normalizers, stats)

    def backbone_parameters(self) -> list:
        return []

    def normalized(self, *inputs: torch.Tensor) -> torch.Tensor:
        flat = torch.cat([n(x) for n, x in zip(self.state_normalizers, inputs, strict=True)], -1)
        return self.net(flat).unflatten(-1, (self.horizon, self.action_dim))  # [B, H, A]

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return self.action_normalizer.inverse(self.normalized(*inputs))


class ToyLoss(nn.Module):
    def __init__(self, policy: ToyPolicy) -> None:
        super().__init__()
        self.policy = policy

    def error(self, batch: TensorDict) -> torch.Tensor:
        prediction = self.policy.normalized(*(batch.get(k) for k in self.policy.in_keys))
        target = self.policy.action_normalizer(batch.get(ACTION_CHUNK))
        valid = ~batch.get(ACTION_IS_PAD)
        return ((prediction - target).abs() * valid.unsqueeze(-1)).mean()

    def forward(self, batch: TensorDict) -> TensorDict:
        return TensorDict({"loss_l1": self.error(batch)})

    @torch.no_grad()
    def validate(self, batch: TensorDict) -> dict:
        return {"l1_chunk": self.error(batch)}


TOY = PolicyFamily(
    name="toy",
    config_class=ToyConfig,
    preset=toy_preset,
    build=ToyPolicy,
    actor=ChunkActor,
    loss=lambda policy, config: ToyLoss(policy),
    recipe="bc_rcp",  # the shared config, with +model.policy=toy
    cameras=False,
    anchor_as_state=True,
)
TOY_RUN = ["+model.policy=toy"]


@pytest.fixture(autouse=True)
def toy_registered(monkeypatch):
    monkeypatch.setitem(FAMILIES, "toy", TOY)


def windows(n: int = 64, horizon: int = 4) -> TensorDict:
    state = torch.randn(n, 3)
    chunk = state[:, None, :2].expand(n, horizon, 2) * torch.arange(1, horizon + 1)[:, None]
    return TensorDict(
        {
            OBSERVATION: {"anchor": state},
            ACTION: chunk[:, 0],
            ACTION_CHUNK: chunk,
            ACTION_IS_PAD: torch.zeros(n, horizon, dtype=torch.bool),
        },
        batch_size=[n],
    )


def test_the_registry_lists_it_and_a_family_must_match_its_config():
    assert policy_names() == ("rcp", "act", "dp", "toy") and family("toy") is TOY
    with pytest.raises(
        ValueError, match=r"unknown policy 'bc'; expected one of \['rcp', 'act', 'dp', 'toy'\]"
    ):
        family("bc")
    with pytest.raises(ValueError, match=r"ToyConfig\.policy must be 'toy2'"):
        PolicyFamily("toy2", ToyConfig, toy_preset, ToyPolicy, ChunkActor, ToyLoss, "bc_rcp")


def test_its_spec_trains_checkpoints_reloads_and_acts(tmp_path):
    from rcp_modules.data.buffer import make_replay_buffer

    data = windows()
    spec = PolicySpec.from_data(ToyConfig(), data, ["anchor"], [])
    assert spec.policy == "toy" and PolicySpec(**spec.to_dict()) == spec
    with pytest.raises(ValueError, match="'toy' policy takes low-dimensional observations only"):
        PolicySpec(**{**spec.to_dict(), "cameras": {"agentview_image": [84, 84]}})
    config = TrainConfig(steps=200, batch_size=32, lr=1e-2, warmup_steps=1, val_every=100)
    trainer = Trainer(spec, config, make_replay_buffer(data, 32), None, tmp_path / "ckpt.pt")
    fit_normalization(trainer.policy, data)
    loss = ToyLoss(trainer.policy)
    before = loss.validate(data)["l1_chunk"]
    trainer.fit(progress=False)
    assert loss.validate(data)["l1_chunk"] < 0.5 * before
    policy, payload = load_policy(tmp_path / "ckpt.pt")
    assert isinstance(policy, ToyPolicy) and family_of(policy) is TOY and payload["step"] == 200
    chunk = make_actor(policy)(data[:5].exclude(ACTION_CHUNK))[ACTION_CHUNK]
    assert chunk.shape == (5, 4, 2)
    actor = make_chunk_actor(spec.to_dict(), policy.state_dict(), EvalConfig(), None, None)
    assert actor(data[:1].exclude(ACTION_CHUNK, ACTION))[ACTION].shape == (1, 2)


def test_acting_options_it_lacks_are_refused():
    check_acting_options("toy", EvalConfig(), TrainConfig(segment_ratio=1.0))  # no RCP warning
    with pytest.raises(
        ValueError, match=r"eval\.parent_latents=false is an option of RCP policies, not 'toy'"
    ):
        check_acting_options("toy", EvalConfig(parent_latents=False))


def test_the_recipe_config_and_the_grid_take_it():
    with initialize_config_dir(str(ROOT / "recipes" / "config"), version_base=None):
        cfg = compose("bc_rcp", [*TOY_RUN, "model.horizon=8", "env=TwoArmLift"])
    assert policy_family(cfg) is TOY
    assert model_config(cfg) == ToyConfig(horizon=8)  # no RCP task defaults
    assert policy_observations(cfg)[0][-1] == "anchor"
    (cell,) = cells(["Lift"], ["toy"], [0])
    assert cell == Cell("Lift", "toy", 0) and cell.command("runs/x", 3, 0)[0] == "recipes/bc_rcp.py"
    assert RECIPE_CONFIGS.evaluation_for(TOY_RUN, "toy")["execution"] == "ensemble"


def test_the_recipe_trains_and_evaluates_it_end_to_end(tmp_path):
    overrides = [
        *TOY_RUN,
        *SHORT_RUN,
        f"data.cache_dir={tmp_path / 'demos'}",
        "eval.episodes=2",
        "eval.horizon=20",
        "progress=false",
    ]
    with initialize_config_dir(str(ROOT / "recipes" / "config"), version_base=None):
        cfg = compose("bc_rcp", overrides)
    results = run(cfg, tmp_path / "run")
    saved = json.loads((tmp_path / "run" / "results.json").read_text())
    assert saved == results.to_dict() and saved["policy"] == "toy" and saved["n_episodes"] == 2
    policy, _ = load_policy(tmp_path / "run" / "checkpoint.pt")
    assert isinstance(policy, ToyPolicy) and observation_key("anchor") in policy.in_keys
