"""Multi-process training under ``torchrun``: the process group, and the few collectives we use.

``torchrun --nproc_per_node=N recipes/bc_rcp.py ...`` starts N copies of the recipe with
``RANK``/``WORLD_SIZE``/``LOCAL_RANK`` set; :func:`init_distributed` joins them into one
process group (gloo on CPU, nccl when training on CUDA). A plain ``python`` run is rank 0 of a
world of one, and every collective here is then a no-op.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist

__all__ = ["Distributed", "init_distributed", "launched_by_torchrun", "shutdown_distributed"]


@dataclass(frozen=True)
class Distributed:
    """Where this process stands in the run: its rank among ``world_size`` processes."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """Rank 0: the process that logs, saves and writes the results."""
        return self.rank == 0

    def barrier(self) -> None:
        if self.enabled:
            dist.barrier()

    def broadcast(self, obj: Any) -> Any:
        """Rank 0's ``obj`` on every rank (e.g. its output directory)."""
        if not self.enabled:
            return obj
        box = [obj]
        dist.broadcast_object_list(box, src=0)
        return box[0]

    def all_gather(self, obj: Any) -> list[Any]:
        """Every rank's ``obj``, in rank order, on every rank."""
        if not self.enabled:
            return [obj]
        out: list[Any] = [None] * self.world_size
        dist.all_gather_object(out, obj)
        return out

    def shard(self, items: list[Any]) -> list[Any]:
        """This rank's share of ``items``: ``items[rank::world_size]``."""
        return items[self.rank :: self.world_size]


def launched_by_torchrun() -> bool:
    return int(os.environ.get("WORLD_SIZE", "1")) > 1


def init_distributed(device: str = "cpu", timeout_s: float = 7200.0) -> Distributed:
    """Join the ``torchrun`` process group (once per process); a world of one outside torchrun.

    ``timeout_s`` bounds every wait on another rank, e.g. while rank 0 collects the demos.
    """
    if not launched_by_torchrun():
        return Distributed()
    rank, world = int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
    local_rank = int(os.environ.get("LOCAL_RANK", rank))
    if not dist.is_initialized():
        from datetime import timedelta

        backend = "nccl" if torch.device(device).type == "cuda" else "gloo"
        if backend == "nccl":
            torch.cuda.set_device(local_rank)
        dist.init_process_group(backend, timeout=timedelta(seconds=timeout_s))
    return Distributed(rank=rank, world_size=world, local_rank=local_rank)


def shutdown_distributed() -> None:
    if dist.is_initialized():
        dist.destroy_process_group()
