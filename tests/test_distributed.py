"""Multi-process training under torchrun (gloo, 2 CPU processes)."""

import json
import os
import subprocess
import sys

import pytest
import torch

from rcp_modules.train.checkpoint import load_checkpoint
from tests.distributed_job import FixedBatch, dataset, gradients, train
from tests.test_recipe import ROOT, SHORT_RUN, recipe_command


def torchrun(*args: str, cwd=ROOT, timeout: int = 600) -> subprocess.CompletedProcess:
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [*command, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )


def test_two_ranks_stay_identical_and_match_one_process(tmp_path):
    done = torchrun("-m", "tests.distributed_job", str(tmp_path))
    assert done.returncode == 0, done.stderr[-3000:]
    load = lambda name: torch.load(tmp_path / name, weights_only=True)  # noqa: E731

    # each rank computed the loss on its own half of the batch; DDP averaged the gradients
    rank0, rank1 = load("fixed_rank0.pt"), load("fixed_rank1.pt")
    single = gradients(train(FixedBatch(dataset()), 1, tmp_path / "single.pt"))
    assert set(rank0) == set(single) and len(single) > 10
    for name in rank0:
        torch.testing.assert_close(rank0[name], rank1[name], rtol=0, atol=0)
        torch.testing.assert_close(rank0[name], single[name], rtol=1e-4, atol=1e-6)
    assert any(g.abs().max() > 1e-3 for g in single.values())
    # with random sampling (and segment/cascade drawn per rank) parameters stay identical ...
    rank0, rank1 = load("sampled_rank0.pt"), load("sampled_rank1.pt")
    for name in rank0:
        torch.testing.assert_close(rank0[name], rank1[name], rtol=0, atol=0)
    # ... while the ranks draw different windows
    batch0, batch1 = load("next_batch_rank0.pt"), load("next_batch_rank1.pt")
    assert not torch.equal(batch0, batch1)
    # rank 0 alone wrote the checkpoint, with both ranks' RNG states
    payload = load_checkpoint(tmp_path / "sampled.pt")
    assert payload["step"] == 4 and len(payload["torch_rng_ranks"]) == 2


@pytest.mark.slow  # 2 x 27 s; test_two_ranks_stay_identical_and_match_one_process stays fast
@pytest.mark.parametrize("recipe", ["bc_rcp", "bc_act"])
def test_torchrun_recipe_trains_on_two_ranks_and_gathers_the_evaluation(tmp_path, recipe):
    command = recipe_command(
        tmp_path, None, *SHORT_RUN, "train.log_every=1", "eval.episodes=3", "eval.horizon=8",
        recipe=recipe,
    )  # fmt: skip
    done = torchrun(*command[1:], cwd=tmp_path)  # hydra's time-stamped run dir
    assert done.returncode == 0, done.stderr[-3000:]
    runs = [p.parent for p in (tmp_path / "outputs").rglob("results.json")]
    assert len(runs) == 1, runs  # both ranks wrote into rank 0's directory
    results = json.loads((runs[0] / "results.json").read_text())
    assert results["world_size"] == 2 and results["global_batch_size"] == 128
    assert results["policy"] == recipe.removeprefix("bc_")
    assert results["train_steps"] == 4 and results["n_episodes"] == 3
    assert results["episodes"]["seeds"] == [1_000_000, 1_000_001, 1_000_002]
    assert results["episodes"]["length"] == [8, 8, 8]
    assert done.stdout.count("success") == 1  # the summary is printed by rank 0 only
    steps = [line.split(",")[0] for line in (runs[0] / "metrics.csv").read_text().splitlines()[1:]]
    assert steps == ["1", "2", "3", "4"]  # one logger: no row written twice
    payload = load_checkpoint(runs[0] / "checkpoint.pt")
    assert payload["world_size"] == 2 and len(payload["torch_rng_ranks"]) == 2
