"""PushOutcome: where a push leaves the door, p(theta_final | z_1, q_1..q_{T-1}) as a Gaussian.

DiffPush samples z_2..z_T jointly with q, and about one in five sampled pushes does not do what
its own z_T says (measured on Table II: the door goes the other way while the classifier likes
the sampled z_T). A sampler cannot check itself, so this small MLP, trained on rollouts of
DiffPush's own samples executed in simulation, predicts the executed outcome of a candidate
push; the harnesses (and a planner) keep the candidate whose predicted outcome best meets the
goal. It reads q in the door frame its own head predicts from z_1, like the other models.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from torch import Tensor, nn

from services.models.backend import DEFAULT_BACKEND, Backend, WeightCache, use_fast
from services.models.checkpoint import PretrainedMixin
from services.models.classifiers import DOOR_RULES
from services.models.door_frame import Frame, frame_head_for, to_door
from services.models.encoder import mlp


@dataclass
class OutcomeConfig:
    """Defaults: the shipped model (checkpoints/microwave/outcome)."""

    d_z: int = 256
    d_q: int = 3
    horizon: int = 8
    hidden: int = 256
    # independently initialised members; their disagreement adds to the predicted variance
    # (a single net was over-confident on held-out assets: 47 % of errors within 1 std)
    ensemble: int = 5
    q_frame: str = "door"
    frame_hidden: int = 256
    frame_uncertainty: bool = False
    # lower bound of the predicted standard deviation (rad): the simulator's own repeatability
    # is ~0.01 rad, a model claiming more certainty only over-ranks lucky candidates
    min_std: float = 0.01

    # what a missing field of a config.json without config_format (format 1) means: the
    # defaults these fields had before they were made the shipped model's (checkpoint.py)
    FORMAT1_DEFAULTS: ClassVar[dict[str, Any]] = dict(hidden=512, ensemble=1)


class PushOutcome(nn.Module, PretrainedMixin):
    config_class = OutcomeConfig
    kind = "outcome"

    def __init__(self, cfg: OutcomeConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or OutcomeConfig()
        n_q = (cfg.horizon - 1) * cfg.d_q
        self.register_buffer("z_mean", torch.zeros(cfg.d_z))
        self.register_buffer("z_std", torch.ones(cfg.d_z))
        self.register_buffer("q_mean", torch.zeros(cfg.d_q))
        self.register_buffer("q_std", torch.ones(cfg.d_q))
        h = cfg.hidden
        self.members = nn.ModuleList(
            mlp([cfg.d_z + n_q, h, h, h, 2], last_act=False, act=nn.SiLU)
            for _ in range(max(1, cfg.ensemble))
        )
        self.frame_head = frame_head_for(
            cfg.q_frame, "q_frame", cfg.d_z, cfg.frame_hidden, cfg.frame_uncertainty
        )
        self.backend: Backend = DEFAULT_BACKEND
        self._stack = WeightCache()

    def door_q(self, z1: Tensor, q: Tensor, frame: Frame | None = None) -> Tensor:
        """World waypoints [B, >=T-1, 3] -> the model's q frame (first T-1 waypoints), in
        `frame` when given (a door frame estimated elsewhere), else in its head's from z1."""
        q = q[:, : self.cfg.horizon - 1]
        if self.frame_head is None:
            return q
        return to_door(q, self.frame_head(z1) if frame is None else frame)

    def member_outputs(self, z1: Tensor, q_frame: Tensor) -> tuple[Tensor, Tensor]:
        """Each member's (mean, std) [M, B] from z_1 and q already in the model's frame."""
        if q_frame.shape[1:] != (self.cfg.horizon - 1, self.cfg.d_q):
            raise ValueError(
                f"q must be [B, {self.cfg.horizon - 1}, {self.cfg.d_q}], got {list(q_frame.shape)}"
            )
        zn = (z1 - self.z_mean) / self.z_std
        qn = ((q_frame - self.q_mean) / self.q_std).flatten(1)
        x = torch.cat([zn, qn], -1)
        if use_fast(self.backend) and len(self.members) > 1:
            out = self._stacked().run(x)
        else:
            out = torch.stack([m(x) for m in self.members])
        return out[..., 0], nn.functional.softplus(out[..., 1]) + self.cfg.min_std

    def _stacked(self) -> _StackedMembers:
        return self._stack.get(self.members, (), lambda: _StackedMembers(self.members))

    def forward_frame(self, z1: Tensor, q_frame: Tensor) -> tuple[Tensor, Tensor]:
        """(mean, std) [B] of the final angle: the members' mixture, moment-matched."""
        return self.mixture(*self.member_outputs(z1, q_frame))

    def forward_views(self, z1s: list[Tensor], q_frame: Tensor) -> tuple[Tensor, Tensor]:
        """(mean, std) [B] from several latents of one initial state (views): every view's
        members join one mixture, so what a single view's latent gets wrong averages out."""
        outs = [self.member_outputs(z, q_frame) for z in z1s]
        return self.mixture(torch.cat([m for m, _ in outs]), torch.cat([s for _, s in outs]))

    def mixture(self, mu: Tensor, std: Tensor) -> tuple[Tensor, Tensor]:
        """Moment-matched (mean, std) [B] of an equal-weight Gaussian mixture [M, B]."""
        mean = mu.mean(0)
        var = (std**2 + mu**2).mean(0) - mean**2
        return mean, var.clamp_min(self.cfg.min_std**2).sqrt()

    def forward(self, z1: Tensor, q: Tensor, frame: Frame | None = None) -> tuple[Tensor, Tensor]:
        """(mean, std) [B] of the final door angle (rad) after executing world q_1..q_{T-1};
        `frame`: see door_q (the model was trained on q in the true door frame, so any
        estimate of it will do, and a better one predicts better)."""
        if q.dim() != 3 or q.shape[1] < self.cfg.horizon - 1 or q.shape[2] != self.cfg.d_q:
            raise ValueError(
                f"q must be [B, >={self.cfg.horizon - 1}, {self.cfg.d_q}], got {list(q.shape)}"
            )
        return self.forward_frame(z1, self.door_q(z1, q, frame))

    def loss(self, z1: Tensor, q_frame: Tensor, final: Tensor) -> Tensor:
        """Gaussian negative log-likelihood of the executed final angles, per member (each
        member is a full model; the ensemble's spread comes from their initialisations)."""
        mu, std = self.member_outputs(z1, q_frame)
        return (torch.log(std) + 0.5 * ((final - mu) / std) ** 2).mean()


class _StackedMembers:
    """The ensemble's members, layer by layer, as one batched matmul each ([M, in, out]
    weights): M small matmuls and activations become one of each."""

    def __init__(self, members: nn.ModuleList) -> None:
        layers = list(zip(*(list(m) for m in members), strict=True))
        self.ops: list[tuple[Tensor, Tensor] | nn.Module] = []
        for same in layers:
            if isinstance(same[0], nn.Linear):
                w = torch.stack([lin.weight.T for lin in same]).contiguous()
                b = torch.stack([lin.bias for lin in same])[:, None]
                self.ops.append((w, b))
            else:  # the activation, parameter-free and the same in every member
                self.ops.append(same[0])

    def run(self, x: Tensor) -> Tensor:
        """x [B, in] -> every member's output [M, B, out]."""
        h = x.expand(len(self.ops[0][0]), *x.shape)  # type: ignore[arg-type]
        for op in self.ops:
            h = torch.baddbmm(op[1], h, op[0]) if isinstance(op, tuple) else op(h)
        return h


def normal_cdf(x: Tensor) -> Tensor:
    return 0.5 * (1 + torch.erf(x / math.sqrt(2.0)))


def rule_probability(mu: Tensor, std: Tensor, op: str, threshold: float) -> Tensor:
    """P(theta op threshold) under N(mu, std^2); op is "<" or ">" (classifiers.DOOR_RULES)."""
    p_below = normal_cdf((threshold - mu) / std)
    if op == "<":
        return p_below
    if op == ">":
        return 1 - p_below
    raise ValueError(f"unknown comparison {op!r} (<, >)")


def rule_log_probability(mu: Tensor, std: Tensor, op: str, threshold: float) -> Tensor:
    """log P(theta op threshold) under N(mu, std^2), stable far in the tails (guidance)."""
    z = (threshold - mu) / std
    if op == "<":
        return torch.special.log_ndtr(z)
    if op == ">":
        return torch.special.log_ndtr(-z)
    raise ValueError(f"unknown comparison {op!r} (<, >)")


def goal_probability(mu: Tensor, std: Tensor, name: str) -> Tensor:
    """P(door predicate `name` holds) under N(mu, std^2); KeyError(name) on unknown names."""
    return rule_probability(mu, std, *DOOR_RULES[name])


def goal_log_probability(mu: Tensor, std: Tensor, name: str) -> Tensor:
    return rule_log_probability(mu, std, *DOOR_RULES[name])
