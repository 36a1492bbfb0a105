"""Run by tests/test_distributed.py under torchrun: train a tiny RCP with DDP, save each rank's
parameters. ``python -m torch.distributed.run --nproc_per_node=2 -m tests.distributed_job OUT``"""

import sys
from pathlib import Path

import torch

from rcp_modules.data.buffer import make_replay_buffer
from rcp_modules.policy.presets import preset
from rcp_modules.train.distributed import init_distributed, shutdown_distributed
from rcp_modules.train.spec import PolicySpec, fit_normalization
from rcp_modules.train.trainer import TrainConfig, Trainer
from tests.helpers import observation_batch


class FixedBatch:
    """A buffer whose every sample is the same batch (makes DDP comparable with one process)."""

    def __init__(self, batch) -> None:
        self.batch = batch

    def sample(self):
        return self.batch.clone()


def tiny_spec() -> PolicySpec:
    model = preset("small", embed_dim=32, num_heads=4, num_blocks=1, encoder_layers=1, dropout=0.0)
    return PolicySpec(model=model.to_dict(), action_dim=8, state={"object-state": 10})


def dataset(n: int = 16):
    """``n`` random windows (no padding), with ``"action"`` for the normalisation statistics."""
    generator_state = torch.get_rng_state()
    torch.manual_seed(0)
    data = observation_batch(n, horizon=16)
    torch.set_rng_state(generator_state)
    data["action"] = data["action_chunk"][:, 0]
    return data


def train(buffer, steps: int, out: Path, distributed=None, segment_ratio: float = 0.0) -> Trainer:
    torch.manual_seed(1)
    config = TrainConfig(
        steps=steps,
        batch_size=8,
        warmup_steps=1,
        segment_ratio=segment_ratio,
        val_every=100,
        ckpt_every=steps,
        log_every=1,
    )
    trainer = Trainer(tiny_spec(), config, buffer, None, out, distributed=distributed)
    fit_normalization(trainer.policy, dataset())
    if distributed is not None:
        torch.manual_seed(100 + distributed.rank)
    trainer.fit(progress=False)
    return trainer


def gradients(trainer: Trainer) -> dict[str, torch.Tensor]:
    """The (clipped) gradients of the trainer's last step, by parameter name."""
    return {n: p.grad.clone() for n, p in trainer.policy.named_parameters() if p.grad is not None}


def main(out: Path) -> None:
    dist = init_distributed()
    data = dataset()
    half = data[dist.rank * 8 : (dist.rank + 1) * 8]
    # 1. cascade mode on fixed halves: the same gradient as one process on the whole batch
    fixed = train(FixedBatch(half), 1, out / "fixed.pt", dist)
    torch.save(gradients(fixed), out / f"fixed_rank{dist.rank}.pt")
    # 2. both modes, each rank sampling its own windows from a replay buffer
    sampled = train(make_replay_buffer(data, 8), 4, out / "sampled.pt", dist, segment_ratio=0.8)
    torch.save(sampled.policy.state_dict(), out / f"sampled_rank{dist.rank}.pt")
    torch.save(
        sampled.train_buffer.sample()["action_chunk"], out / f"next_batch_rank{dist.rank}.pt"
    )
    shutdown_distributed()


if __name__ == "__main__":
    main(Path(sys.argv[1]))
