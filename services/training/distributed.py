"""Training over several processes (`torchrun --nproc-per-node N dimsam train ...`).

The process group is joined only when torchrun's variables (RANK, WORLD_SIZE, LOCAL_RANK)
are set, so a plain `dimsam train` never touches torch.distributed. Every rank holds the
whole dataset and seeds one generator identically, so every rank draws the same global
batch and the same noise; a loss that returns `LossTerms` then evaluates only its block of
that batch (`batch_rows`) and `fit` combines the blocks into exactly the global batch's
loss: the configured batch stays the global one and the run matches one process up to
float summation order. A loss returning a plain tensor is computed whole on every rank
(correct, no faster). Only rank 0 writes checkpoints, logs and progress bars.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist
from torch import Tensor, nn

# torchrun's variables; the group is joined only when all are set
TORCHRUN_ENV = ("RANK", "WORLD_SIZE", "LOCAL_RANK")
# "gloo" or "nccl"; default nccl when CUDA is there, gloo otherwise
BACKEND_ENV = "DIMSAM_DIST_BACKEND"


@dataclass(frozen=True)
class DistInfo:
    """This process's place in the group (rank 0 of 1 when there is no group)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def active(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def info() -> DistInfo:
    if not (dist.is_available() and dist.is_initialized()):
        return DistInfo()
    return DistInfo(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))


def is_main() -> bool:
    return info().is_main


def init_from_env(backend: str | None = None) -> DistInfo:
    """Join the process group torchrun describes, once; without torchrun's variables (or
    with WORLD_SIZE 1) this process trains alone and nothing is initialised."""
    if dist.is_available() and dist.is_initialized():
        return info()
    if any(k not in os.environ for k in TORCHRUN_ENV) or int(os.environ["WORLD_SIZE"]) <= 1:
        return DistInfo()
    local_rank = int(os.environ["LOCAL_RANK"])
    cuda = torch.cuda.is_available()
    backend = backend or os.environ.get(BACKEND_ENV) or ("nccl" if cuda else "gloo")
    if backend not in ("gloo", "nccl"):
        raise ValueError(f"{BACKEND_ENV} must be gloo or nccl, got {backend!r}")
    if cuda:
        # one GPU per process: `pick_device()`'s "cuda" is this rank's card
        torch.cuda.set_device(local_rank % torch.cuda.device_count())
    dist.init_process_group(backend)
    return info()


def shutdown() -> None:
    """Leave the group `init_from_env` joined (nothing when there is none)."""
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def barrier() -> None:
    if info().active:
        dist.barrier()


def _comm_device() -> torch.device:
    # nccl moves CUDA tensors only
    if info().active and dist.get_backend() == "nccl":
        return torch.device("cuda", torch.cuda.current_device())
    return torch.device("cpu")


def all_sum(x: Tensor) -> Tensor:
    """Sum of `x` over the ranks (x itself alone); no gradient."""
    if not info().active:
        return x.detach()
    y = x.detach().to(_comm_device(), torch.float64).clone()
    dist.all_reduce(y)
    return y.to(x.device, x.dtype)


def agree(value: float) -> float:
    """Rank 0's `value` on every rank (a decision all ranks must take alike)."""
    if not info().active:
        return value
    t = torch.tensor([value], dtype=torch.float64, device=_comm_device())
    dist.broadcast(t, 0)
    return float(t.item())


def batch_rows(n: int, d: DistInfo | None = None) -> slice:
    """This rank's (or `d`'s) contiguous block of a global batch of `n` rows: blocks differ by
    at most one row (DistributedSampler's split without its padding, which repeats rows)."""
    d = d or info()
    return slice(d.rank * n // d.world_size, (d.rank + 1) * n // d.world_size)


@dataclass
class LossTerms:
    """A loss `num / den` over a global batch, as this rank's share: `num` the sum of its rows'
    terms (with gradient), `den` the sum of its rows' share of the normaliser (the row count
    for a mean). `fit` sums both over the ranks, so the loss is the global batch's."""

    num: Tensor
    den: Tensor


def row_mean(loss: Tensor, rows: int) -> Tensor | LossTerms:
    """A loss that is the mean over this rank's `rows` rows of the global batch, as fit
    takes it: the tensor itself alone (bit for bit the loss of one process), its
    `LossTerms` under a group, so that the ranks' means combine into the batch's."""
    if not info().active:
        return loss
    return LossTerms(loss * rows, torch.tensor(float(rows), device=loss.device))


class _Call(nn.Module):
    """Routes a loss closure through DistributedDataParallel's forward, so that its
    gradient hooks are armed, while the closure calls whatever methods of the model it needs
    (`model.loss(...)`, not only `forward`)."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, fn: Callable[[Any], Any], arg: Any) -> tuple[Tensor, ...]:
        out = fn(arg)
        return (out.num, out.den) if isinstance(out, LossTerms) else (out,)


def loss_step(model: nn.Module) -> Callable[[Callable[[Any], Any], Any], tuple[Tensor, Tensor]]:
    """`step(loss_fn, arg) -> (loss to backpropagate, global loss value)`: under a group, the
    model's gradients are averaged by DDP and a `LossTerms` loss is scaled so that the average
    is the global batch's gradient; alone, the loss as it is."""
    d = info()
    call: nn.Module = _Call(model)
    if d.active:
        # some models hold parameters a stage does not train (e.g. a frame head fitted before)
        call = nn.parallel.DistributedDataParallel(call, find_unused_parameters=True)

    def step(loss_fn: Callable[[Any], Any], arg: Any) -> tuple[Tensor, Tensor]:
        out = call(loss_fn, arg)
        if len(out) == 1:
            return out[0], out[0].detach()
        num, den = out
        # one all-reduce for both sums (a step is a few ms on small models)
        tot_num, tot_den = all_sum(torch.stack([num.detach(), den.detach().to(num)]))
        tot_den = tot_den.clamp_min(1)
        return num / tot_den * d.world_size, tot_num / tot_den

    return step
