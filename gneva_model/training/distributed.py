"""Multi-process training (torchrun, DDP): where a process stands and what rank 0 decides.

Budget runs decide on rank 0's clock only and send the decision to all ranks
(:func:`broadcast_from_main`), so that every rank runs the same steps.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import TypeVar

import torch
import torch.distributed as dist

from gneva_data.errors import ConfigError

_T = TypeVar("_T")


@dataclass(frozen=True)
class DistInfo:
    """Process-group coordinates (``world_size == 1`` when not distributed)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        """Whether this is a distributed run (more than one process)."""
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """Whether this is rank 0 (the process that logs and writes checkpoints)."""
        return self.rank == 0


def dist_from_env() -> DistInfo:
    """Read ``RANK`` / ``WORLD_SIZE`` / ``LOCAL_RANK`` as set by torchrun."""
    if "RANK" not in os.environ or "WORLD_SIZE" not in os.environ:
        return DistInfo()
    try:
        return DistInfo(
            rank=int(os.environ["RANK"]),
            world_size=int(os.environ["WORLD_SIZE"]),
            local_rank=int(os.environ.get("LOCAL_RANK", os.environ["RANK"])),
        )
    except ValueError as exc:
        raise ConfigError(
            f"torchrun environment: RANK/WORLD_SIZE/LOCAL_RANK not integers ({exc})"
        ) from exc


def resolve_device(name: str, info: DistInfo) -> torch.device:
    """``cpu`` or ``cuda[:LOCAL_RANK]``; :class:`ConfigError` if CUDA is asked for but absent."""
    if name == "cpu":
        return torch.device("cpu")
    if name == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError("device 'cuda' requested but torch.cuda.is_available() is False")
        return torch.device("cuda", info.local_rank % torch.cuda.device_count())
    raise ConfigError(f"device must be 'cpu' or 'cuda', found {name!r}")


def broadcast_from_main(info: DistInfo, value: _T) -> _T:
    """Rank 0's ``value`` on every rank (``value`` itself when not distributed).

    Budget runs decide on rank 0's clock only (the plan, every deadline stop, every re-fit) and
    send the decision to all ranks, so that every rank runs the same steps (ranks that stopped
    on their own clocks would disagree and hang in the next collective).
    """
    if not info.enabled:
        return value
    box = [value]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def _main_flag(info: DistInfo, device: torch.device, flag: bool) -> bool:
    """Rank 0's ``flag`` on every rank (one tiny broadcast; ``flag`` when not distributed)."""
    if not info.enabled:
        return flag
    where = device if dist.get_backend() == "nccl" else torch.device("cpu")
    t = torch.tensor([1 if flag else 0], dtype=torch.int32, device=where)
    dist.broadcast(t, src=0)
    return bool(t.item())
