"""The choice rule: how candidate pushes are drawn, checked and chosen, once.

``PushSampler`` asks a sampler client (in-process, HTTP or Zenoh: the same interface) for a
protocol's candidates and ranks them:

1. Draw k DiffPush samples per decision (bidirectional towards a target observation, or
   classifier-guided towards a door predicate). With the mirror reading, half of them come
   from the observation reflected through the scene's mirror plane; the service predicts
   every candidate's outcome from both readings.
2. The start test: q_1, the pre-contact waypoint, must clear the observed cloud (the tool
   radius plus sensor margin); with the surface check, starts that also keep off the
   complete surface the decoder reconstructs from z_1 go first
   (``sim.perception.clearance.rank_by_clearance``).
3. Among the clear starts, the best by the selection rule: the push-outcome model's expected
   squared error to the target angle (bidirectional), or its log-probability of the goal
   (guided). The rest follow in order of preference, what an arm falls back on.

The paper tables, the ranking audit, the demo and the planner's push streams all call this
object; it never touches the simulator's ground truth.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from planner_client.samplers.candidates import PushCandidates
from planner_client.samplers.protocols import (
    HEADLINE,
    BidirectionalProtocol,
    GuidedProtocol,
    Protocol,
)
from planner_client.samplers.readings import Reading, read
from shared_schemas import ModelsResponse, Operation, TrajectorySamples
from shared_schemas.client import SamplerClientBase
from sim.perception.clearance import SURFACE_POINTS, cloud_clearance, rank_by_clearance

# the decoder's noise seed of the start test's surfaces: row m of a call is seeded
# SURFACE_SEED + m (reproducible, and apart from the sampling seeds)
SURFACE_SEED = 0x5EED_D0C
# latents one decode request carries (the service's default limit is 256)
DECODE_CHUNK = 64


def expected_error_score(mu: np.ndarray, std: np.ndarray, target: float) -> np.ndarray:
    """Minus the expected squared error (error^2 + variance) of predicted final angles
    N(mu, std^2) to the target angle: what the bidirectional ranking maximises."""
    return -((np.asarray(mu) - target) ** 2 + np.asarray(std) ** 2)


def medoid(q: np.ndarray) -> int:
    """The candidate of q [k, T, 3] with the smallest summed distance to the others."""
    flat = np.asarray(q, dtype=np.float64).reshape(len(q), -1)
    d = np.sqrt(((flat[:, None] - flat[None]) ** 2).sum(-1))
    return int(d.sum(1).argmin())


class PushSampler:
    """``PushSampler(client, protocol)``: readings of observations, candidate pushes towards
    a target observation or a goal predicate, and the closed loop's checks.

    Every method takes a batch (one entry per object or episode) and sends its requests
    together, so the service can merge them into shared forward passes; ``seeds[i]`` makes
    entry i's samples reproducible (sample j draws from seed + j)."""

    def __init__(self, client: SamplerClientBase, protocol: Protocol = HEADLINE) -> None:
        self.client = client
        self.protocol = protocol
        self._info: ModelsResponse | None = None

    # --- what the service offers ----------------------------------------------------------

    @property
    def info(self) -> ModelsResponse:
        if self._info is None:
            self._info = self.client.models()
        return self._info

    @property
    def has_outcome(self) -> bool:
        return any(m.kind == "outcome" for m in self.info.models)

    @property
    def mirror(self) -> bool:
        """Whether readings include the mirror reading: the protocol asks for it and the
        service declares the plane."""
        wants = self.protocol.bidirectional.mirror or self.protocol.guided.mirror
        return wants and self.info.mirror_plane_x is not None

    def bidirectional_select(self) -> str:
        """The bidirectional selection rule, with "auto" resolved."""
        return _resolve(self.protocol.bidirectional.select, self.has_outcome, "clearance")

    def guided_select(self) -> str:
        """The guided selection rule, with "auto" resolved."""
        return _resolve(self.protocol.guided.select, self.has_outcome, "classifier")

    # --- observations ---------------------------------------------------------------------

    def read(self, observations: Sequence[Sequence[np.ndarray]]) -> list[Reading]:
        """Readings of observations (each: its views' clouds [N, 3])."""
        return read(self.client, observations, self.mirror)

    def at_target(self, readings: Sequence[Reading], target_angles: Sequence[float]) -> list[bool]:
        """The bidirectional closed loop's test: is the angle read from each new observation
        within at_target_tol of its target angle?"""
        tol = self.protocol.bidirectional.at_target_tol
        out = []
        for r, a in zip(readings, target_angles, strict=True):
            if r.angle is None:
                raise ValueError("the service reads no door angles: no at-target test")
            out.append(abs(r.angle - float(a)) < tol)
        return out

    def goal_holds(self, readings: Sequence[Reading], goal: str) -> list[bool]:
        """The guided closed loop's test: the learned classifier of `goal` on each reading's
        (first view's) latent."""
        if not readings:
            return []
        z = np.stack([r.z[0] for r in readings])
        p = self.client.classify(z, [goal]).probabilities[goal]
        return [x > 0.5 for x in p]

    # --- decisions ------------------------------------------------------------------------

    def toward_target(
        self,
        initial: Sequence[Reading],
        target: Sequence[Reading],
        seeds: Sequence[int],
        target_angles: Sequence[float] | None = None,
    ) -> list[PushCandidates]:
        """Bidirectional candidates from each initial reading to its target reading, ranked
        towards `target_angles` (default: the angle read from each target observation)."""
        cfg = self.protocol.bidirectional
        if target_angles is None:
            if any(t.angle is None for t in target):
                raise ValueError("the service reads no door angles: give target_angles")
            target_angles = [float(t.angle) for t in target]  # type: ignore[arg-type]
        _check_rows(initial, seeds, target, target_angles)
        use_mirror = cfg.mirror and self.mirror and _all_mirrored(initial, target)
        fields = []
        for r1, rT, s, a in zip(initial, target, seeds, target_angles, strict=True):
            f = _request(cfg, r1, s, use_mirror, rT)
            if cfg.outcome_scale > 0:
                f.update(outcome_target=float(a), outcome_scale=cfg.outcome_scale)
            fields.append(f)
        samples = self.client.sample_many(Operation.DIFFPUSH_BIDIRECTIONAL, fields)
        select = self.bidirectional_select()
        surfaces = self._surfaces(initial, cfg.surface_check and cfg.candidates > 1)
        out = []
        for m, (r1, s, a) in enumerate(zip(initial, samples, target_angles, strict=True)):
            mu, std = _outcomes(s)
            score = None
            if select == "outcome":
                if mu is None or std is None:
                    raise ValueError("select 'outcome' needs a service with a push-outcome model")
                score = expected_error_score(mu, std, float(a))
            first = medoid(s.q) if select == "medoid" and cfg.candidates > 1 else None
            out.append(
                _ranked(s, r1, score, None if surfaces is None else surfaces[m], first, mu, std)
            )
        return out

    def toward_goal(
        self, initial: Sequence[Reading], goal: str, seeds: Sequence[int]
    ) -> list[PushCandidates]:
        """Guided candidates from each initial reading towards door predicate `goal`."""
        cfg = self.protocol.guided
        if goal not in self.info.classifiers:
            raise ValueError(f"unknown goal {goal!r}; the service has {self.info.classifiers}")
        _check_rows(initial, seeds)
        use_mirror = cfg.mirror and self.mirror and _all_mirrored(initial)
        og = cfg.outcome_scale(goal) if self.has_outcome else 0.0
        fields = []
        for r1, s in zip(initial, seeds, strict=True):
            f = _request(cfg, r1, s, use_mirror)
            f.update(guidance=[(goal, cfg.scale)], outcome_scale=og)
            fields.append(f)
        samples = self.client.sample_many(Operation.DIFFPUSH_GUIDED, fields)
        select = self.guided_select()
        surfaces = self._surfaces(initial, cfg.surface_check and cfg.candidates > 1)
        out = []
        for m, (r1, s) in enumerate(zip(initial, samples, strict=True)):
            mu, std = _outcomes(s)
            if select == "outcome":
                if s.outcome_probabilities is None or s.outcome_log_probabilities is None:
                    raise ValueError("select 'outcome' needs a service with a push-outcome model")
                p = np.asarray(s.outcome_probabilities[goal], dtype=np.float64)
                # ranked by log P: P rounds to 1.0 for confident candidates and ties would
                # fall to seed order; log P still orders them by their predicted margin
                score = np.asarray(s.outcome_log_probabilities[goal], dtype=np.float64)
            else:
                if s.final_probabilities is None:
                    raise ValueError("the service returned no classifier probabilities")
                p = np.asarray(s.final_probabilities[goal], dtype=np.float64)
                score = p
            surf = None if surfaces is None else surfaces[m]
            out.append(_ranked(s, r1, score, surf, None, mu, std, p))
        return out

    def forward(self, initial: Sequence[Reading], seeds: Sequence[int]) -> list[PushCandidates]:
        """Unconditioned candidates from each initial reading (the forward sampler p(q_1, z_2,
        ..., q_T | z_1)), drawn with the guided decision's sampler settings and ranked by the
        start test alone: what rejection sampling tests post hoc against a goal predicate."""
        cfg = self.protocol.guided
        _check_rows(initial, seeds)
        use_mirror = cfg.mirror and self.mirror and _all_mirrored(initial)
        fields = [_request(cfg, r1, s, use_mirror) for r1, s in zip(initial, seeds, strict=True)]
        for f in fields:  # the forward request reads one view and no other ones
            for k in [k for k in f if k.startswith(("frame_latents", "initial_views"))]:
                del f[k]
        samples = self.client.sample_many(Operation.DIFFPUSH_FORWARD, fields)
        out = []
        for r1, s in zip(initial, samples, strict=True):
            mu, std = _outcomes(s)
            out.append(_ranked(s, r1, None, None, None, mu, std))
        return out

    # --- the start test's decoded surfaces ------------------------------------------------

    def _surfaces(self, initial: Sequence[Reading], wanted: bool) -> list[np.ndarray] | None:
        """The complete surface [SURFACE_POINTS, 3] the decoder reconstructs from each
        initial reading's (first view's) latent, when `wanted`; row m's decoder noise is
        seeded SURFACE_SEED + m."""
        if not wanted:
            return None
        z = np.stack([r.z[0] for r in initial])
        out: list[np.ndarray] = []
        for a in range(0, len(z), DECODE_CHUNK):
            d = self.client.decode(z[a : a + DECODE_CHUNK], SURFACE_POINTS, seed=SURFACE_SEED + a)
            out.extend(np.asarray(d.points, dtype=np.float64))
        return out


def _resolve(select: str, has_outcome: bool, fallback: str) -> str:
    if select == "auto":
        return "outcome" if has_outcome else fallback
    if select == "outcome" and not has_outcome:
        raise ValueError("select 'outcome' needs a service with a push-outcome model")
    return select


def _all_mirrored(*groups: Sequence[Reading]) -> bool:
    """Whether every reading carries its mirrored latents: a state the planner predicted
    (a sampled z_T, not an observation) has none, and is sampled from as it is."""
    return all(r.z_mirrored is not None for g in groups for r in g)


def _check_rows(initial: Sequence[Reading], seeds: Sequence[int], *others: Sequence[Any]) -> None:
    for o in (seeds, *others):
        if len(o) != len(initial):
            raise ValueError(f"{len(initial)} initial readings but {len(o)} seeds / targets")


def _request(
    cfg: BidirectionalProtocol | GuidedProtocol,
    r1: Reading,
    seed: int,
    mirror: bool,
    rT: Reading | None = None,
) -> dict[str, Any]:
    """The DiffPush request fields of one decision: the first views condition the sampler,
    the other views locate the door frame (initial and target views) and join the outcome
    prediction (initial views), each with its mirrored reading."""
    if r1.views != cfg.views or (rT is not None and rT.views != cfg.views):
        raise ValueError(f"the protocol reads {cfg.views} view(s) per observation")
    f: dict[str, Any] = {
        "z1": r1.z[0],
        "num_samples": cfg.candidates,
        "seed": int(seed),
        "steps": cfg.steps,
        "sampler": cfg.sampler,
    }
    if rT is not None:
        f["zT"] = rT.z[0]
    readings = [("", r1.z, None if rT is None else rT.z)]
    if mirror:
        if r1.z_mirrored is None or (rT is not None and rT.z_mirrored is None):
            raise ValueError("mirror protocol: the readings carry no mirrored latents")
        f["z1_mirrored"] = r1.z_mirrored[0]
        if rT is not None:
            f["zT_mirrored"] = rT.z_mirrored[0]  # type: ignore[index]
        readings.append(("_mirrored", r1.z_mirrored, None if rT is None else rT.z_mirrored))
    if cfg.views > 1:
        for suffix, z1, zT in readings:
            others = z1[1:] if zT is None else np.concatenate([z1[1:], zT[1:]])
            f[f"frame_latents{suffix}"] = others
            f[f"initial_views{suffix}"] = z1[1:]
    return f


def _outcomes(s: TrajectorySamples) -> tuple[np.ndarray | None, np.ndarray | None]:
    if s.predicted_final_angle is None or s.predicted_final_std is None:
        return None, None
    return (
        np.asarray(s.predicted_final_angle, dtype=np.float64),
        np.asarray(s.predicted_final_std, dtype=np.float64),
    )


def _ranked(
    s: TrajectorySamples,
    r1: Reading,
    score: np.ndarray | None,
    surface: np.ndarray | None,
    first: int | None,
    mu: np.ndarray | None,
    std: np.ndarray | None,
    p_goal: np.ndarray | None = None,
) -> PushCandidates:
    """The candidates of one decision, ranked by the start test and `score` (or with
    `first` forced to the front: the medoid rule)."""
    q = np.asarray(s.q, dtype=np.float64)
    k = len(q)
    clearance = cloud_clearance(q[:, 0], r1.cloud)
    sc = None if surface is None else cloud_clearance(q[:, 0], surface)
    if k == 1:
        order = np.zeros(1, dtype=int)
    elif first is not None:
        order = np.array([first] + [j for j in range(k) if j != first])
    else:
        order = rank_by_clearance(clearance, score, sc)
    branches = tuple(s.branches) if s.branches is not None else ("observed",) * k
    return PushCandidates(
        q=q,
        z=np.asarray(s.z),
        branches=branches,
        mirror_plane_x=s.mirror_plane_x,
        order=np.asarray(order, dtype=int),
        cloud_clearance=clearance,
        surface_clearance=sc,
        predicted_angle=mu,
        predicted_std=std,
        p_goal=p_goal,
        score=score,
        seed=s.seed,
    )
