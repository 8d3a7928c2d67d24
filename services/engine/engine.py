"""The engine: executes every shared_schemas operation on the served ModelBundle(s).

It is transport-agnostic and synchronous. ``validate`` runs the model- and limit-dependent
checks (raising ``ContractError`` naming the field); ``batch_key`` / ``rows`` tell the dynamic
batcher which requests may share one forward pass; ``execute`` runs such a group as one
batch and splits the outputs back per request.

Determinism: sample ``i`` of a request with seed ``s`` draws ALL of its randomness from
``torch.Generator().manual_seed(s + i)`` (see docs/MODEL_API.md), so a seeded request gives
the same samples alone or merged with others. Unseeded requests get a fresh random seed,
which is reported back in the response so any result can be reproduced.
"""

from __future__ import annotations

import logging
import secrets
from collections.abc import Hashable, Mapping, Sequence
from typing import Any, NamedTuple, Protocol

import numpy as np
import torch
from pydantic import BaseModel

from services.models.mirror import reflect_x
from shared_schemas import (
    ClassifyRequest,
    ClassifyResponse,
    CollisionRequest,
    CollisionResponse,
    ContractError,
    DecodeRequest,
    DecodeResponse,
    DiffPushBackwardRequest,
    DiffPushBidirectionalRequest,
    DiffPushForwardRequest,
    EncodeRequest,
    EncodeResponse,
    ErrorCode,
    GuidedDiffPushRequest,
    Limits,
    ModelDims,
    ModelInfo,
    ModelsResponse,
    Operation,
    TrajectorySamples,
)

log = logging.getLogger("dimsam.engine")

_MIRRORED = ("z1_mirrored", "zT_mirrored")
# other observations a DiffPush request may carry, [V, d_z] each (with *_mirrored readings)
_VIEWS = ("frame_latents", "initial_views")

DEFAULT_TRAINING_STEPS = 250
SAMPLERS: list[Any] = ["ddpm", "ddim"]
# Operations that run through the batcher (models / health are answered directly).
COMPUTE_OPS: frozenset[Operation] = frozenset(
    {
        Operation.ENCODE,
        Operation.DECODE,
        Operation.DIFFPUSH_FORWARD,
        Operation.DIFFPUSH_BACKWARD,
        Operation.DIFFPUSH_BIDIRECTIONAL,
        Operation.DIFFPUSH_GUIDED,
        Operation.CLASSIFY,
        Operation.COLLISION,
    }
)
_MODES: dict[Operation, str] = {
    Operation.DIFFPUSH_FORWARD: "forward",
    Operation.DIFFPUSH_BACKWARD: "backward",
    Operation.DIFFPUSH_BIDIRECTIONAL: "bidirectional",
    Operation.DIFFPUSH_GUIDED: "guided",
}


class Bundle(Protocol):
    """What the engine needs from services.models.bundle.ModelBundle (docs/MODEL_API.md)."""

    dims: ModelDims
    version: str

    @property
    def classifier_names(self) -> list[str]: ...

    def model_infos(self) -> list[ModelInfo]: ...

    def encode(self, points: torch.Tensor) -> torch.Tensor: ...

    def decode(
        self, latents: torch.Tensor, num_points: int, generators: list[torch.Generator]
    ) -> torch.Tensor: ...

    def sample_trajectories(
        self,
        mode: Any,
        z1: torch.Tensor | None,
        zT: torch.Tensor | None,
        generators: list[torch.Generator],
        steps: int | None = None,
        sampler: Any = "ddpm",
        guidance: Any = (),
        **options: Any,
    ) -> tuple[torch.Tensor, torch.Tensor]: ...

    def classify(self, latents: torch.Tensor, names: list[str]) -> dict[str, torch.Tensor]: ...

    def collision(
        self,
        latents: torch.Tensor,
        obstacle_pose: torch.Tensor,
        obstacle_size: torch.Tensor,
        frame_latents: torch.Tensor | None = None,
    ) -> torch.Tensor: ...


def _numpy(t: torch.Tensor) -> np.ndarray[Any, Any]:
    return np.ascontiguousarray(t.detach().to("cpu", torch.float32).numpy())


def _generators(seed: int, n: int) -> list[torch.Generator]:
    return [torch.Generator().manual_seed(seed + i) for i in range(n)]


def _rows(fields: dict[str, Any], a: int, b: int) -> dict[str, Any]:
    """Rows a:b of per-sample arrays (or of dicts of them) as JSON-ready lists."""
    out: dict[str, Any] = {}
    for k, v in fields.items():
        if isinstance(v, dict):
            out[k] = {n: [float(x) for x in arr[a:b]] for n, arr in v.items()}
        else:
            out[k] = [float(x) for x in v[a:b]]
    return out


def _has_mirrored(req: Any) -> bool:
    """Whether a DiffPush request carries a mirrored reading (z1_mirrored / zT_mirrored)."""
    return any(getattr(req, m, None) is not None for m in _MIRRORED)


def _plane(bundle: Any) -> float | None:
    """The mirror plane a bundle declares (ModelBundle.mirror_plane_x), else None."""
    value = getattr(bundle, "mirror_plane_x", None)
    return None if value is None else float(value)


def _view_count(req: Any, name: str) -> int | None:
    """How many other views a request carries in field `name` (None: the field is unset)."""
    value = getattr(req, name, None)
    return None if value is None else int(value.shape[0])


class OutcomeInputs(NamedTuple):
    """What the outcome model reads each sample row with: its initial latent, the other
    observations locating the door frame ([rows, V, d_z] or None) and other views of the
    initial state ([rows, V, d_z] or None)."""

    z1: torch.Tensor
    frames: torch.Tensor | None
    views: torch.Tensor | None


def _frame(zT: torch.Tensor | None, frames: torch.Tensor | None) -> torch.Tensor | None:
    """The observations besides z_1 that locate the door frame: the target state's (a
    bidirectional sample knows it), then any other views."""
    if zT is None:
        return frames
    return zT if frames is None else torch.cat([zT.detach()[:, None], frames], 1)


def _fresh_seed() -> int:
    # Leaves headroom so seed + i stays below 2**63 for every row.
    return secrets.randbits(62)


class SamplerEngine:
    """Holds the bundles and turns batches of validated requests into responses."""

    def __init__(
        self,
        bundles: Mapping[str, Bundle],
        limits: Limits | None = None,
        device: torch.device | str = "cpu",
    ) -> None:
        if not bundles:
            raise ValueError("the engine needs at least one bundle")
        self.bundles: dict[str, Bundle] = dict(bundles)
        self.limits = limits or Limits()
        self.device = torch.device(device)
        first = next(iter(self.bundles.values()))
        self.dims: ModelDims = first.dims
        self.version: str = str(first.version)

    # --- lookups ----------------------------------------------------------------------------

    @property
    def object_types(self) -> list[str]:
        return list(self.bundles)

    def bundle_for(self, object_type: str) -> Bundle:
        try:
            return self.bundles[object_type]
        except KeyError:
            raise ContractError(
                f"no model for object type {object_type!r}; served: {self.object_types}",
                "object_type",
                ErrorCode.NOT_FOUND,
            ) from None

    def default_steps(self, bundle: Bundle) -> int:
        value = getattr(bundle, "default_steps", None)
        if value is None:  # ModelBundle: the DiffPush config's training steps
            cfg = getattr(getattr(bundle, "diffpush", None), "cfg", None)
            value = getattr(cfg, "n_steps", DEFAULT_TRAINING_STEPS)
        return int(value)

    def models(self) -> ModelsResponse:
        infos: list[ModelInfo] = []
        for bundle in self.bundles.values():
            infos.extend(bundle.model_infos())
        first = next(iter(self.bundles.values()))
        return ModelsResponse(
            models=infos,
            dims=self.dims,
            classifiers=list(first.classifier_names),
            samplers=SAMPLERS,
            default_steps=self.default_steps(first),
            mirror_plane_x=_plane(first),
        )

    # --- validation and grouping ------------------------------------------------------------

    def validate(self, op: Operation, req: BaseModel) -> None:
        """Model- and limit-dependent checks; raises ContractError naming the field."""
        object_type = str(getattr(req, "object_type", "microwave"))
        bundle = self.bundle_for(object_type)
        check = getattr(req, "check", None)
        if callable(check):
            check(bundle.dims, self.limits)
        names = set(bundle.classifier_names)
        if isinstance(req, ClassifyRequest) and req.classifiers is not None:
            for i, name in enumerate(req.classifiers):
                if name not in names:
                    raise ContractError(
                        f"unknown classifier {name!r}; available: {sorted(names)}",
                        f"classifiers.{i}",
                    )
        if isinstance(req, GuidedDiffPushRequest):
            for i, term in enumerate(req.guidance):
                if term.classifier not in names:
                    raise ContractError(
                        f"unknown classifier {term.classifier!r}; available: {sorted(names)}",
                        f"guidance.{i}.classifier",
                    )
        if isinstance(req, GuidedDiffPushRequest | DiffPushBidirectionalRequest):
            if req.outcome_scale > 0 and getattr(bundle, "outcome", None) is None:
                raise ContractError(
                    "this checkpoint has no push-outcome model; send outcome_scale 0",
                    "outcome_scale",
                )
        if isinstance(req, EncodeRequest) and req.points.shape[1] < 1:
            raise ContractError("empty point cloud", "points")
        no_plane = "this checkpoint declares no mirror plane (encoder mirror_plane_x)"
        if isinstance(req, EncodeRequest) and req.mirror and _plane(bundle) is None:
            raise ContractError(f"{no_plane}; send mirror false", "mirror")
        for name in _MIRRORED:
            if getattr(req, name, None) is not None and _plane(bundle) is None:
                raise ContractError(f"{no_plane}; leave {name} out", name)

    def batch_key(self, op: Operation, req: Any) -> Hashable:
        """Requests with equal keys may be merged into one forward pass."""
        if op is Operation.ENCODE:
            return (op, req.object_type, int(req.points.shape[1]), bool(req.mirror))
        if op is Operation.DECODE:
            return (op, req.object_type, int(req.num_points))
        if op in _MODES:
            bundle = self.bundle_for(req.object_type)
            steps = req.steps if req.steps is not None else self.default_steps(bundle)
            guided = isinstance(req, GuidedDiffPushRequest)
            guidance = tuple((g.classifier, float(g.scale)) for g in req.guidance) if guided else ()
            outcome = float(req.outcome_scale) if guided else 0.0
            if isinstance(req, DiffPushBidirectionalRequest):
                outcome = float(req.outcome_scale)
            mirror = _has_mirrored(req)
            # requests merge only when their other views stack into one tensor
            views = tuple(_view_count(req, name) for name in _VIEWS)
            return (op, req.object_type, int(steps), req.sampler, guidance, outcome, mirror, views)
        if op is Operation.CLASSIFY:
            names = req.classifiers
            return (op, req.object_type, tuple(names) if names is not None else None)
        if op is Operation.COLLISION:
            return (op, req.object_type)
        raise ContractError(f"operation {op.value} is not batched", None, ErrorCode.NOT_FOUND)

    def rows(self, op: Operation, req: Any) -> int:
        if op is Operation.ENCODE:
            return int(req.points.shape[0])
        if op in (Operation.DECODE, Operation.CLASSIFY, Operation.COLLISION):
            return int(req.latents.shape[0])
        if op in _MODES:
            return int(req.num_samples)
        return 1

    # --- execution --------------------------------------------------------------------------

    def run(self, op: Operation, req: BaseModel) -> BaseModel:
        """Validate and execute one request on its own (no batching)."""
        self.validate(op, req)
        return self.execute(op, [req])[0]

    def execute(self, op: Operation, reqs: Sequence[Any]) -> list[BaseModel]:
        """Run requests that share one ``batch_key`` as a single forward pass."""
        if not reqs:
            return []
        bundle = self.bundle_for(reqs[0].object_type)
        if op is Operation.ENCODE:
            return self._encode(bundle, reqs)
        if op is Operation.DECODE:
            return self._decode(bundle, reqs)
        if op in _MODES:
            return self._diffpush(bundle, op, reqs)
        if op is Operation.CLASSIFY:
            return self._classify(bundle, reqs)
        if op is Operation.COLLISION:
            return self._collision(bundle, reqs)
        raise ContractError(f"operation {op.value} is not executable", None, ErrorCode.NOT_FOUND)

    def _tensor(self, arrays: list[np.ndarray[Any, Any]]) -> torch.Tensor:
        # concatenate copies, so read-only zero-copy wire buffers are fine here.
        return torch.from_numpy(np.concatenate(arrays, axis=0).astype(np.float32, copy=False)).to(
            self.device
        )

    @staticmethod
    def _splits(sizes: list[int]) -> list[tuple[int, int]]:
        out, start = [], 0
        for n in sizes:
            out.append((start, start + n))
            start += n
        return out

    def _encode(self, bundle: Bundle, reqs: Sequence[EncodeRequest]) -> list[BaseModel]:
        points = self._tensor([r.points for r in reqs])
        with torch.no_grad():
            zt = bundle.encode(points)
        z = _numpy(zt)
        angles = None
        if getattr(bundle, "reads_angle", False):  # an optional ModelBundle capability
            read = bundle.read_angle  # type: ignore[attr-defined]
            angles = _numpy(read(points, latents=zt)).tolist()  # the head reuses z
        frames = None
        if getattr(bundle, "reads_frame", False):  # an optional ModelBundle capability
            frames = _numpy(bundle.read_frame(zt))  # type: ignore[attr-defined]
        plane = _plane(bundle) if reqs[0].mirror else None  # batch_key: one value per batch
        zm = None
        if plane is not None:
            with torch.no_grad():
                zm = _numpy(bundle.encode_mirrored(points))  # type: ignore[attr-defined]
        sizes = [int(r.points.shape[0]) for r in reqs]
        return [
            EncodeResponse(
                latents=z[a:b],
                model_version=bundle.version,
                door_angles=None if angles is None else angles[a:b],
                door_frames=None if frames is None else frames[a:b],
                mirrored_latents=None if zm is None else zm[a:b],
                mirror_plane_x=plane,
            )
            for a, b in self._splits(sizes)
        ]

    def _decode(self, bundle: Bundle, reqs: Sequence[DecodeRequest]) -> list[BaseModel]:
        gens: list[torch.Generator] = []
        for r in reqs:
            gens.extend(
                _generators(r.seed if r.seed is not None else _fresh_seed(), len(r.latents))
            )
        with torch.no_grad():
            pts = _numpy(
                bundle.decode(self._tensor([r.latents for r in reqs]), reqs[0].num_points, gens)
            )
        sizes = [int(r.latents.shape[0]) for r in reqs]
        return [
            DecodeResponse(points=pts[a:b], model_version=bundle.version)
            for a, b in self._splits(sizes)
        ]

    def _diffpush(self, bundle: Bundle, op: Operation, reqs: Sequence[Any]) -> list[BaseModel]:
        mode = _MODES[op]
        first = reqs[0]
        steps = first.steps if first.steps is not None else self.default_steps(bundle)
        seeds = [r.seed if r.seed is not None else _fresh_seed() for r in reqs]
        gens: list[torch.Generator] = []
        for r, s in zip(reqs, seeds, strict=True):
            gens.extend(_generators(s, r.num_samples))

        # Each request's samples: the observed reading's first, then (with mirrored readings)
        # its last num_samples // 2 drawn from the mirrored ones and reflected back to world.
        # batch_key keeps requests with and without mirrored readings apart.
        n_mirror = [r.num_samples // 2 if _has_mirrored(r) else 0 for r in reqs]
        mirrored = torch.tensor(
            [
                j >= r.num_samples - k
                for r, k in zip(reqs, n_mirror, strict=True)
                for j in range(r.num_samples)
            ]
        )
        plane = _plane(bundle) if _has_mirrored(first) else None

        def rows_of(name: str, swap: bool) -> torch.Tensor | None:
            """The condition `name` of every sample row, from the reading the row was drawn
            from, or (swap) from the other reading; None when the requests lack it."""
            rows = []
            for r, k in zip(reqs, n_mirror, strict=True):
                own, alt = getattr(r, name, None), getattr(r, f"{name}_mirrored", None)
                if own is None or (swap and alt is None):
                    return None
                if swap:
                    own, alt = alt, own
                rows.append(np.broadcast_to(own[None], (r.num_samples - k, *own.shape)))
                if k:
                    rows.append(np.broadcast_to(alt[None], (k, *own.shape)))
            return self._tensor(rows)

        guidance: list[tuple[str, float]] = []
        outcome: list[tuple[str, float]] = []
        if isinstance(first, GuidedDiffPushRequest):
            guidance = [(g.classifier, float(g.scale)) for g in first.guidance]
            if first.outcome_scale > 0:
                outcome = [(g.classifier, float(first.outcome_scale)) for g in first.guidance]
        z1, zT = rows_of("z1", False), rows_of("zT", False)
        frames, views = rows_of("frame_latents", False), rows_of("initial_views", False)
        kw: dict[str, Any] = {} if frames is None else {"frame_latents": frames}
        if mode == "guided":
            # classifier guidance differentiates through the classifiers: autograd stays on.
            if outcome:
                kw["outcome_guidance"] = outcome
            z, q = bundle.sample_trajectories(
                mode, z1, None, gens, steps=steps, sampler=first.sampler, guidance=guidance, **kw
            )
            z = z.detach()
            with torch.no_grad():
                names = [name for name, _ in guidance]
                final = {k: _numpy(v) for k, v in bundle.classify(z[:, -1], names).items()}
        elif getattr(first, "outcome_scale", 0.0) > 0:  # bidirectional, guided to an angle
            targets = torch.tensor(
                [float(r.outcome_target) for r in reqs for _ in range(r.num_samples)],
                device=self.device,
            )
            kw["outcome_target"] = (targets, float(first.outcome_scale))
            z, q = bundle.sample_trajectories(
                mode, z1, zT, gens, steps=steps, sampler=first.sampler, **kw
            )
            z, q = z.detach(), q.detach()
            final = {}
        else:
            with torch.no_grad():
                z, q = bundle.sample_trajectories(
                    mode, z1, zT, gens, steps=steps, sampler=first.sampler, **kw
                )
            final = {}
        # bidirectional samples know both states: the outcome model reads q in their frame
        zt = z[:, -1] if mode == "bidirectional" else None
        own = OutcomeInputs(z[:, 0], _frame(zt, frames), views)
        other = None
        if plane is not None and mode != "backward":  # backward: no other z_1 is known
            z1o = rows_of("z1", True)
            if z1o is not None:
                zto = rows_of("zT", True) if zt is not None else None
                other = OutcomeInputs(
                    z1o,
                    _frame(zto, rows_of("frame_latents", True)),
                    rows_of("initial_views", True),
                )
        q_world = q
        if plane is not None:
            q_world = torch.where(mirrored[:, None, None], reflect_x(q, plane), q)
        pred = self._predicted_outcomes(bundle, own, q, [g for g, _ in guidance], other, plane)
        zn, qn = _numpy(z), _numpy(q_world)
        branch = ["mirrored" if m else "observed" for m in mirrored.tolist()]
        out: list[BaseModel] = []
        for (a, b), r, s in zip(
            self._splits([r.num_samples for r in reqs]), reqs, seeds, strict=True
        ):
            out.append(
                TrajectorySamples(
                    z=zn[a:b],
                    q=qn[a:b],
                    model_version=bundle.version,
                    sampler=r.sampler,
                    steps=int(steps),
                    seed=s,
                    final_probabilities=(
                        {k: [float(x) for x in v[a:b]] for k, v in final.items()} if final else None
                    ),
                    branches=branch[a:b] if plane is not None else None,
                    mirror_plane_x=plane,
                    **_rows(pred, a, b),
                )
            )
        return out

    @staticmethod
    def _predicted_outcomes(
        bundle: Bundle,
        own: OutcomeInputs,
        q: torch.Tensor,
        goals: list[str],
        other: OutcomeInputs | None = None,
        plane: float | None = None,
    ) -> dict[str, Any]:
        """The push-outcome model's prediction for each sample, when the bundle has one.
        `own`: each row's own reading (q is in its frame). `other`: the rows' other reading
        through the mirror plane, where every row has one; the prediction is then the equal
        mixture of both readings' (the outcome is invariant under the reflection, the
        networks' errors on the two readings only partly agree)."""
        outcome = getattr(bundle, "outcome", None)
        if outcome is None:
            return {}
        from services.models.classifiers import DOOR_RULES
        from services.models.outcome import goal_log_probability, goal_probability

        predict = bundle.predict_outcome  # type: ignore[attr-defined]
        with torch.no_grad():
            mu, std = predict(own.z1.detach(), q.detach(), own.frames, own.views)
            if other is not None and plane is not None:
                mu2, std2 = predict(
                    other.z1, reflect_x(q.detach(), plane), other.frames, other.views
                )
                mu, std = outcome.mixture(torch.stack([mu, mu2]), torch.stack([std, std2]))
        out: dict[str, Any] = {
            "predicted_final_angle": _numpy(mu),
            "predicted_final_std": _numpy(std),
        }
        known = [g for g in goals if g in DOOR_RULES]
        if known:
            out["outcome_probabilities"] = {g: _numpy(goal_probability(mu, std, g)) for g in known}
            out["outcome_log_probabilities"] = {
                g: _numpy(goal_log_probability(mu, std, g)) for g in known
            }
        return out

    def _classify(self, bundle: Bundle, reqs: Sequence[ClassifyRequest]) -> list[BaseModel]:
        names = (
            list(reqs[0].classifiers)
            if reqs[0].classifiers is not None
            else list(bundle.classifier_names)
        )
        with torch.no_grad():
            probs = {
                k: _numpy(v).reshape(-1)
                for k, v in bundle.classify(self._tensor([r.latents for r in reqs]), names).items()
            }
        out: list[BaseModel] = []
        for a, b in self._splits([int(r.latents.shape[0]) for r in reqs]):
            p = {k: [float(x) for x in v[a:b]] for k, v in probs.items()}
            out.append(
                ClassifyResponse(
                    probabilities=p,
                    labels={k: [x > 0.5 for x in v] for k, v in p.items()},
                    model_version=bundle.version,
                )
            )
        return out

    def _collision(self, bundle: Bundle, reqs: Sequence[CollisionRequest]) -> list[BaseModel]:
        # a request without frame latents reads each row's frame from itself; a batch in
        # which none has them sends none (the model then reads the latents themselves)
        frames = None
        if any(r.frame_latents is not None for r in reqs):
            frames = self._tensor(
                [r.latents if r.frame_latents is None else r.frame_latents for r in reqs]
            )
        with torch.no_grad():
            p = _numpy(
                bundle.collision(
                    self._tensor([r.latents for r in reqs]),
                    self._tensor([r.obstacle_pose for r in reqs]),
                    self._tensor([r.obstacle_size for r in reqs]),
                    frames,
                )
            ).reshape(-1)
        return [
            CollisionResponse(probability=[float(x) for x in p[a:b]], model_version=bundle.version)
            for a, b in self._splits([int(r.latents.shape[0]) for r in reqs])
        ]

    # --- warm-up ----------------------------------------------------------------------------

    def warmup(self, steps: int = 2, batch_sizes: Sequence[int] = (1,)) -> None:
        """Run every operation once on tiny inputs (allocations, kernels, lazy init), and
        DiffPush at each of ``batch_sizes`` rows: oneDNN builds its kernels per input shape,
        and the first request of a new shape would otherwise pay for it."""
        for object_type, bundle in self.bundles.items():
            d = bundle.dims
            z = np.zeros((d.d_z,), np.float32)
            names = list(bundle.classifier_names)
            reqs: list[tuple[Operation, BaseModel]] = [
                (
                    Operation.ENCODE,
                    EncodeRequest(
                        object_type=object_type,
                        points=np.zeros((min(d.n_points, 256), 3), np.float32),
                    ),
                ),
                (
                    Operation.DECODE,
                    DecodeRequest(object_type=object_type, latents=z, num_points=16, seed=0),
                ),
                (
                    Operation.DIFFPUSH_FORWARD,
                    DiffPushForwardRequest(object_type=object_type, z1=z, steps=steps, seed=0),
                ),
                (
                    Operation.DIFFPUSH_BACKWARD,
                    DiffPushBackwardRequest(object_type=object_type, zT=z, steps=steps, seed=0),
                ),
                (
                    Operation.DIFFPUSH_BIDIRECTIONAL,
                    DiffPushBidirectionalRequest(
                        object_type=object_type, z1=z, zT=z, steps=steps, seed=0
                    ),
                ),
                (Operation.CLASSIFY, ClassifyRequest(object_type=object_type, latents=z)),
                (
                    Operation.COLLISION,
                    CollisionRequest(
                        object_type=object_type,
                        latents=z,
                        obstacle_pose=np.zeros(4, np.float32),
                        obstacle_size=np.ones(3, np.float32),
                    ),
                ),
            ]
            if names:
                reqs.append(
                    (
                        Operation.DIFFPUSH_GUIDED,
                        GuidedDiffPushRequest.model_validate(
                            {
                                "object_type": object_type,
                                "z1": z,
                                "steps": steps,
                                "seed": 0,
                                "guidance": [{"classifier": names[0], "scale": 1.0}],
                            }
                        ),
                    )
                )
            for op, req in reqs:
                self.run(op, req)
            for rows in sorted(set(batch_sizes) - {1}):
                self.run(
                    Operation.DIFFPUSH_BIDIRECTIONAL,
                    DiffPushBidirectionalRequest(
                        object_type=object_type, z1=z, zT=z, steps=1, seed=0, num_samples=rows
                    ),
                )
            log.info("warmed up %s", object_type)
