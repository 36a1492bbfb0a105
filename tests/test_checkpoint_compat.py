"""Checkpoints written before the code moved into rooms (rcp 0.1.0 at commit ae8c16b, when
``rcp_modules`` was flat) still load, predict the same chunks and resume training.

``tests/data/{rcp,act}_ae8c16b.pt`` were written by that commit's ``Trainer`` (tiny state-only
RCP and ACT configs, two steps on ``tests.helpers.episode`` windows); ``*_expected.pt`` hold
three observations and the chunks that commit's ``make_actor(load_policy(...))`` gave for
them. A checkpoint holds tensors, numbers and strings only (``weights_only`` loading): no
class or module path, so the move cannot break it, and this test keeps it that way.
"""

from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from rcp_modules.data.buffer import make_replay_buffer, window_dataset
from rcp_modules.keys import ACTION_CHUNK, OBSERVATION
from rcp_modules.train.checkpoint import load_checkpoint
from rcp_modules.train.spec import PolicySpec, load_policy, make_actor
from rcp_modules.train.trainer import TrainConfig, Trainer
from tests.helpers import episode

DATA = Path(__file__).parent / "data"


@pytest.mark.parametrize("policy", ["rcp", "act"])
def test_a_checkpoint_of_the_flat_layout_predicts_the_same_chunks(policy):
    expected = torch.load(DATA / f"{policy}_ae8c16b_expected.pt", weights_only=True)
    observations = TensorDict({OBSERVATION: expected[OBSERVATION]}, batch_size=[3])
    loaded, payload = load_policy(DATA / f"{policy}_ae8c16b.pt")
    assert payload["spec"]["policy"] == policy and payload["step"] == 2
    with torch.no_grad():
        chunk = make_actor(loaded)(observations)[ACTION_CHUNK]
    torch.testing.assert_close(chunk, expected[ACTION_CHUNK])


@pytest.mark.parametrize("policy", ["rcp", "act"])
def test_a_checkpoint_of_the_flat_layout_resumes_training(tmp_path, policy):
    path = tmp_path / "resumed.pt"
    path.write_bytes((DATA / f"{policy}_ae8c16b.pt").read_bytes())
    episodes = [episode(12, image=False, seed=i) for i in range(3)]
    for ep in episodes:
        ep.obs["anchor"] = ep.actions.copy()
    data = window_dataset(episodes, horizon=16)
    spec = PolicySpec(**load_checkpoint(path)["spec"])
    config = TrainConfig(steps=4, batch_size=4, warmup_steps=1, val_every=100, ckpt_every=2)
    trainer = Trainer(spec, config, make_replay_buffer(data, 4), None, path)
    trainer.restore(path)
    assert trainer.step == 2
    trainer.fit(progress=False)
    assert trainer.step == 4 and load_checkpoint(path)["step"] == 4
