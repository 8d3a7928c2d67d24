"""ModelBundle: every learned model of one object type, loaded together (docs/MODEL_API.md)."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import torch
from torch import Tensor, nn

from services.models.angle_estimator import DoorAngleEstimator
from services.models.backend import Backend, check_backend
from services.models.baselines import EBMConfig, EnergyModel, RegressionConfig, RegressionModel
from services.models.checkpoint import ChecksumError, state_sha256
from services.models.classifiers import (
    DOOR_RULES,
    DoorClassifierConfig,
    DoorClassifiers,
    door_guidance,
)
from services.models.collision import CollisionConfig, PairwiseCollision
from services.models.decoder import DecoderConfig, FoldingDecoder
from services.models.diffpush import DiffPush, DiffPushConfig
from services.models.door_frame import from_door
from services.models.encoder import EncoderConfig, PointNet2Encoder
from services.models.mirror import reflect_x
from services.models.outcome import (
    OutcomeConfig,
    PushOutcome,
    goal_log_probability,
    goal_probability,
    normal_cdf,
)
from shared_schemas import ModelDims, ModelInfo

MANIFEST = "manifest.json"
TARGET_BAND = 0.05  # rad, outcome-target guidance (see ModelBundle.outcome_guidance_fn)
# 2: the version also covers every component's configuration (1: weights only)
BUNDLE_FORMAT = 2

# component name -> class; the directory under the bundle is the component name
COMPONENTS: dict[str, type] = {
    "encoder": PointNet2Encoder,
    "decoder": FoldingDecoder,
    "diffpush": DiffPush,
    "door_classifiers": DoorClassifiers,
    "collision": PairwiseCollision,
    "regression": RegressionModel,
    "ebm": EnergyModel,
    "outcome": PushOutcome,
    "angle_estimator": DoorAngleEstimator,
}
REQUIRED = ("encoder", "decoder", "diffpush", "door_classifiers", "collision")


def config_digest(model: nn.Module) -> str:
    """sha256 of a component's configuration (sorted-key JSON): as its config.json holds it
    when loaded or saved, else its dataclass."""
    cfg = getattr(model, "saved_config", None) or _jsonable(model.cfg)  # type: ignore[attr-defined]
    return digest_config(cfg)


def digest_config(cfg: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(cfg, sort_keys=True).encode()).hexdigest()


def bundle_version(
    object_type: str, checksums: dict[str, str], configs: dict[str, str] | None = None
) -> str:
    """Version string derived from the components' weight checksums and (manifest format 2)
    their configuration digests: an inference option such as the encoder's test_subsets
    changes what a bundle returns, so it changes the version too."""
    if configs is None:  # format 1: weights only
        joined = "".join(f"{n}:{checksums[n]};" for n in sorted(checksums))
    else:
        joined = "".join(f"{n}:{checksums[n]}:{configs[n]};" for n in sorted(checksums))
    return f"{object_type}-{hashlib.sha256(joined.encode()).hexdigest()[:12]}"


def default_repo_checkpoint(object_type: str = "microwave") -> Path:
    return Path(__file__).resolve().parents[2] / "checkpoints" / object_type


def small_configs(dims: ModelDims) -> dict[str, Any]:
    """Small but complete networks (tests, service development): the shipped layouts (the
    config defaults) with narrow layers, and a few options kept as the small networks always
    had them so tests and tiny training runs see what they did: one encoder subset at
    inference, no mirror plane declared (tests set one where they need it), q loss weight 30."""
    return {
        "encoder": EncoderConfig(
            d_z=dims.d_z,
            n_points=min(dims.n_points, 256),
            sa1_centers=32,
            sa1_k=8,
            sa1_mlp=(16, 32),
            sa2_centers=8,
            sa2_k=8,
            sa2_mlp=(32, 64),
            global_mlp=(64, 64),
            test_subsets=1,
            mirror_plane_x=None,
        ),
        "decoder": DecoderConfig(d_z=dims.d_z, hidden=64),
        "diffpush": DiffPushConfig(
            d_z=dims.d_z,
            d_q=dims.d_q,
            horizon=dims.horizon,
            dim=16,
            dim_mults=(1, 2),
            z_pca_dims=min(8, dims.d_z),
            q_loss_weight=30.0,
        ),
        "door_classifiers": DoorClassifierConfig(d_z=dims.d_z, hidden=32),
        "collision": CollisionConfig(d_z=dims.d_z, hidden=32),
        "regression": RegressionConfig(d_z=dims.d_z, d_q=dims.d_q, horizon=dims.horizon, hidden=64),
        "ebm": EBMConfig(d_z=dims.d_z, d_q=dims.d_q, horizon=dims.horizon, hidden=64),
        "outcome": OutcomeConfig(
            d_z=dims.d_z,
            d_q=dims.d_q,
            horizon=dims.horizon,
            hidden=64,
            frame_hidden=32,
            ensemble=2,
        ),
    }


def default_configs(dims: ModelDims) -> dict[str, Any]:
    """The configuration `dimsam train` uses by default: the config defaults (the shipped
    model's configuration), sized to `dims`."""
    return {
        "encoder": EncoderConfig(d_z=dims.d_z, n_points=min(dims.n_points, 512)),
        "decoder": DecoderConfig(d_z=dims.d_z),
        "diffpush": DiffPushConfig(d_z=dims.d_z, d_q=dims.d_q, horizon=dims.horizon),
        "door_classifiers": DoorClassifierConfig(d_z=dims.d_z),
        "collision": CollisionConfig(d_z=dims.d_z),
        "regression": RegressionConfig(d_z=dims.d_z, d_q=dims.d_q, horizon=dims.horizon),
        "ebm": EBMConfig(d_z=dims.d_z, d_q=dims.d_q, horizon=dims.horizon),
        "outcome": OutcomeConfig(d_z=dims.d_z, d_q=dims.d_q, horizon=dims.horizon),
    }


class ModelBundle:
    def __init__(
        self,
        dims: ModelDims,
        models: dict[str, nn.Module],
        object_type: str = "microwave",
        checksums: dict[str, str] | None = None,
        metrics: dict[str, Any] | None = None,
        data_manifest_sha256: str | None = None,
        commit: str | None = None,
    ) -> None:
        missing = [n for n in REQUIRED if n not in models]
        if missing:
            raise ValueError(f"bundle is missing components {missing}")
        self.dims = dims
        self.models = models
        self.object_type = object_type
        self.checksums = checksums or {n: state_sha256(m) for n, m in models.items()}
        self.metrics = metrics or {}
        self.data_manifest_sha256 = data_manifest_sha256
        self.commit = commit
        self.version = bundle_version(object_type, self.checksums, self.config_digests())
        for m in models.values():
            m.eval()

    @property
    def backend(self) -> Backend:
        """The inference backend its networks run on (services/models/backend.py)."""
        return self.diffpush.net.backend

    def set_backend(self, name: str) -> ModelBundle:
        """Run every network that has a fast form on backend `name` ("reference", "fast");
        the outputs agree to float round-off (tests/services/models/test_backend.py)."""
        backend = check_backend(name)
        for m in (self.diffpush.net, self.encoder, self.outcome):
            if m is not None:
                m.backend = backend
        return self

    def config_digests(self) -> dict[str, str]:
        return {n: config_digest(m) for n, m in self.models.items()}

    # --- components ------------------------------------------------------------------------
    @property
    def encoder(self) -> PointNet2Encoder:
        return self.models["encoder"]  # type: ignore[return-value]

    @property
    def decoder(self) -> FoldingDecoder:
        return self.models["decoder"]  # type: ignore[return-value]

    @property
    def diffpush(self) -> DiffPush:
        return self.models["diffpush"]  # type: ignore[return-value]

    @property
    def door(self) -> DoorClassifiers:
        return self.models["door_classifiers"]  # type: ignore[return-value]

    @property
    def collision_model(self) -> PairwiseCollision:
        return self.models["collision"]  # type: ignore[return-value]

    @property
    def outcome(self) -> PushOutcome | None:
        """The push-outcome model, when the checkpoint has one (optional component)."""
        return self.models.get("outcome")  # type: ignore[return-value]

    @property
    def angle_estimator(self) -> DoorAngleEstimator | None:
        """The door-angle estimator, when the checkpoint has one (optional component)."""
        return self.models.get("angle_estimator")  # type: ignore[return-value]

    @property
    def device(self) -> torch.device:
        return self.diffpush.z_mean.device

    @property
    def classifier_names(self) -> list[str]:
        return list(self.door.cfg.names)

    # --- construction / persistence --------------------------------------------------------
    @classmethod
    def random_init(
        cls,
        dims: ModelDims | None = None,
        seed: int = 0,
        object_type: str = "microwave",
        size: Literal["small", "default"] = "small",
        device: str | torch.device = "cpu",
    ) -> ModelBundle:
        """An untrained but complete bundle (deterministic in ``seed``)."""
        dims = dims or ModelDims()
        cfgs = small_configs(dims) if size == "small" else default_configs(dims)
        torch.manual_seed(seed)  # module init uses the global generator
        g_state = torch.random.get_rng_state()
        try:
            models = {n: COMPONENTS[n](cfg) for n, cfg in cfgs.items()}
        finally:
            torch.random.set_rng_state(g_state)
        for m in models.values():
            m.to(device)
        return cls(dims, models, object_type=object_type, metrics={"trained": False})

    def save_pretrained(self, path: str | Path) -> Path:
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        entries = {}
        for name, m in self.models.items():
            digest = m.save_pretrained(path / name)  # type: ignore[operator]
            self.checksums[name] = digest
            entries[name] = {"kind": m.kind, "path": name, "sha256": digest}  # type: ignore[attr-defined]
        self.version = bundle_version(self.object_type, self.checksums, self.config_digests())
        manifest = {
            "format": BUNDLE_FORMAT,
            "object_type": self.object_type,
            "version": self.version,
            "dims": self.dims.model_dump(),
            "models": entries,
            "data_manifest_sha256": self.data_manifest_sha256,
            "commit": self.commit,
            "metrics": self.metrics,
        }
        (path / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=True))
        return path

    @classmethod
    def from_pretrained(
        cls, path: str | Path | None = None, device: str | torch.device = "cpu"
    ) -> ModelBundle:
        """Load every component listed in manifest.json, verifying each sha256."""
        path = Path(path) if path is not None else default_repo_checkpoint()
        manifest = json.loads((path / MANIFEST).read_text())
        dims = ModelDims(**manifest["dims"])
        models: dict[str, nn.Module] = {}
        checksums: dict[str, str] = {}
        for name, entry in manifest["models"].items():
            klass = COMPONENTS.get(name)
            if klass is None:
                raise ValueError(f"{path}: unknown component {name!r}")
            try:
                models[name] = klass.from_pretrained(path / entry["path"], device, entry["sha256"])
            except ChecksumError as e:
                raise ChecksumError(f"component {name!r}: {e}") from e
            checksums[name] = entry["sha256"]
        b = cls(
            dims,
            models,
            object_type=manifest.get("object_type", "microwave"),
            checksums=checksums,
            metrics=manifest.get("metrics", {}),
            data_manifest_sha256=manifest.get("data_manifest_sha256"),
            commit=manifest.get("commit"),
        )
        stated = manifest.get("version")
        # a format-1 manifest's version covers the weights only: check it that way (the
        # loaded bundle then carries the format-2 version, which covers the configs too)
        if manifest.get("format", 1) < 2:
            computed = bundle_version(b.object_type, b.checksums)
        else:
            computed = b.version
        if stated and stated != computed:
            raise ChecksumError(f"{path}: version {stated} != computed {computed}")
        return b

    def to(self, device: str | torch.device) -> ModelBundle:
        for m in self.models.values():
            m.to(device)
        return self

    def model_infos(self) -> list[ModelInfo]:
        infos = []
        for name, m in self.models.items():
            extra: dict[str, Any] = {
                "parameters": sum(p.numel() for p in m.parameters()),
                "config": _jsonable(m.cfg),  # type: ignore[attr-defined]
            }
            if name == "door_classifiers":
                extra["classifiers"] = self.classifier_names
            if name in self.metrics.get("components", {}):
                extra["metrics"] = self.metrics["components"][name]
            infos.append(
                ModelInfo(
                    name=name,
                    kind=m.kind,  # type: ignore[attr-defined]
                    version=self.version,
                    checksum=self.checksums[name],
                    dims=self.dims,
                    object_types=[self.object_type],
                    extra=extra,
                )
            )
        return infos

    # --- calls (docs/MODEL_API.md) ---------------------------------------------------------
    @torch.no_grad()
    def encode(self, points: Tensor) -> Tensor:
        if points.dim() != 3 or points.shape[-1] != 3:
            raise ValueError(f"points must be [B, N, 3], got {list(points.shape)}")
        return self.encoder(points.to(self.device).float())

    @property
    def mirror_plane_x(self) -> float | None:
        """The plane x = c the training scenes are mirror-symmetric about (the encoder's
        config), or None: then nothing is read through a reflection."""
        return self.encoder.cfg.mirror_plane_x

    def encode_mirrored(self, points: Tensor) -> Tensor:
        """Latents [B, d_z] of clouds [B, N, 3] reflected through mirror_plane_x: the
        mirror-image object's state (services/models/mirror.py). Samples drawn from them are
        reflected back with `reflect_x` before they are executed."""
        if self.mirror_plane_x is None:
            raise ValueError("this checkpoint declares no mirror plane (encoder mirror_plane_x)")
        if points.dim() != 3 or points.shape[-1] != 3:
            raise ValueError(f"points must be [B, N, 3], got {list(points.shape)}")
        return self.encode(reflect_x(points, self.mirror_plane_x))

    @property
    def reads_angle(self) -> bool:
        """Whether read_angle works: an angle estimator, or an encoder with an angle head."""
        return self.angle_estimator is not None or self.encoder.angle_head is not None

    @torch.no_grad()
    def read_angle(self, points: Tensor, latents: Tensor | None = None) -> Tensor:
        """Door angles [B] (rad) read from partial clouds [B, N, 3]: by the angle estimator when
        the checkpoint has one, else by the encoder's angle head on z (`latents`, the clouds'
        own encodings when the caller has them, saves encoding them again)."""
        if points.dim() != 3 or points.shape[-1] != 3 or points.shape[0] == 0:
            raise ValueError(f"points must be [B>0, N, 3], got {list(points.shape)}")
        if self.angle_estimator is not None:
            return self.angle_estimator.read(points.to(self.device).float())
        if self.encoder.angle_head is None:
            raise ValueError("no angle read-out: no angle estimator and no encoder angle head")
        if latents is None:
            latents = self.encode(points)
        elif latents.shape != (points.shape[0], self.dims.d_z):
            raise ValueError(
                f"latents must be [{points.shape[0]}, {self.dims.d_z}], got {list(latents.shape)}"
            )
        return self.encoder.angle_head(latents.to(self.device).float()).squeeze(-1)

    @property
    def reads_frame(self) -> bool:
        """Whether read_frame works: DiffPush has a door-frame head."""
        return bool(self.diffpush.door_frame)

    @torch.no_grad()
    def read_frame(self, latents: Tensor) -> Tensor:
        """The door's hinge frame [B, 4, 3] read from latents [B, d_z] by DiffPush's frame
        head: rows origin (on the hinge axis), e_r (hinge to the closed door's free edge), e_v
        (the opening direction), up (the hinge axis); world frame."""
        if not self.reads_frame:
            raise ValueError("no door frame read-out: DiffPush has no door-frame head")
        self._check_latents(latents, "latents")
        origin, basis = self.diffpush.predict_frame(latents.to(self.device).float(), None)
        return torch.cat([origin[:, None], basis.transpose(1, 2)], dim=1)

    @torch.no_grad()
    def decode(
        self, latents: Tensor, num_points: int, generators: list[torch.Generator] | None = None
    ) -> Tensor:
        self._check_latents(latents, "latents")
        return self.decoder.decode(latents.to(self.device).float(), num_points, generators)

    def guidance_fn(self, guidance: Sequence[tuple[str, float]], use_noisy: bool | None = None):
        """Gradient of sum_k s_k log p_k(c_k(z_T) = True) w.r.t. x_t (see services.diffusion)."""
        return door_guidance(self.diffpush, self.door, guidance, use_noisy)

    def outcome_guidance_fn(
        self,
        mode: str,
        z1: Tensor,
        zT: Tensor | None,
        goals: Sequence[tuple[str, float]] = (),
        target: tuple[Tensor, float] | None = None,
    ):
        """Gradient w.r.t. x_t of what executing the sample's q is predicted to do: for each
        (predicate, s), s log P(predicate after the push); for target = (angles [B], s),
        s log P(|theta_final - angle| < TARGET_BAND). The push-outcome model reads the world q
        of the predicted clean x_0 (eps treated as constant, like the clean classifiers), in
        the door frame `mode`'s samples use, from z1; classifier guidance steers z_T, this
        steers the waypoints themselves."""
        oc = self.outcome
        if oc is None:
            raise ValueError("outcome guidance needs a push-outcome model (`dimsam train outcome`)")
        terms = [(n, float(s)) for n, s in goals]
        for n, _ in terms:
            DOOR_RULES[n]  # KeyError(name) on unknown, before any sampling
        dp = self.diffpush
        d = dp.x_dz
        z1 = z1.to(self.device).float()
        c1, cT = dp.conditioning(mode, z1, None if zT is None else zT.to(z1))
        frame = dp.predict_frame(c1, cT) if dp.door_frame else None
        tgt = None if target is None else (target[0].to(z1).view(-1), float(target[1]))

        def fn(x: Tensor, t: Tensor, eps: Tensor) -> Tensor:
            x = x.detach().requires_grad_(True)
            a = dp.schedule.abar(t).to(x).view(-1, 1, 1)
            x0 = (x - (1 - a).sqrt() * eps) / a.sqrt()
            q = x0[..., d:] * dp.q_std + dp.q_mean
            if frame is not None:
                q = from_door(q, frame)
            mu, std = oc(z1, q)
            obj = torch.zeros_like(mu)
            for name, s in terms:
                obj = obj + s * goal_log_probability(mu, std, name)
            if tgt is not None:
                # log P(|theta - target| < TARGET_BAND): flat once the push is predicted to
                # land inside the band, so it only moves samples that would miss
                hi = normal_cdf((tgt[0] + TARGET_BAND - mu) / std)
                lo = normal_cdf((tgt[0] - TARGET_BAND - mu) / std)
                obj = obj + tgt[1] * torch.log((hi - lo).clamp_min(1e-6))
            (g,) = torch.autograd.grad(obj.sum(), x)
            return g

        return fn

    def sample_trajectories(
        self,
        mode: Literal["forward", "backward", "bidirectional", "guided"],
        z1: Tensor | None,
        zT: Tensor | None,
        generators: list[torch.Generator],
        steps: int | None = None,
        sampler: Literal["ddpm", "ddim"] = "ddpm",
        guidance: Sequence[tuple[str, float]] = (),
        use_noisy_classifiers: bool | None = None,
        outcome_guidance: Sequence[tuple[str, float]] = (),
        outcome_target: tuple[Tensor, float] | None = None,
        frame_latents: Tensor | None = None,
    ) -> tuple[Tensor, Tensor]:
        """`outcome_guidance` / `outcome_target` (needs z1 and a push-outcome model) add the
        gradients of `outcome_guidance_fn` to classifier guidance. `frame_latents` [B, d_z]
        or [B, V, d_z]: other observations of the same object; the door frame the sampled q
        is placed in is estimated from them too (DiffPush.sample)."""
        if mode == "guided" and not guidance and not outcome_guidance:
            raise ValueError("mode 'guided' needs at least one (classifier, scale) term")
        if z1 is not None:
            self._check_latents(z1, "z1", len(generators))
        if zT is not None:
            self._check_latents(zT, "zT", len(generators))
        if frame_latents is not None:
            self._check_frame_latents(frame_latents, len(generators))
        gfns = [self.guidance_fn(guidance, use_noisy_classifiers)]
        if outcome_guidance or outcome_target is not None:
            if z1 is None:
                raise ValueError("outcome guidance needs z1")
            if outcome_target is not None and outcome_target[0].numel() != len(generators):
                raise ValueError("outcome_target needs one angle per row")
            gfns.append(self.outcome_guidance_fn(mode, z1, zT, outcome_guidance, outcome_target))
        active = [f for f in gfns if f is not None]
        gfn = active[0] if len(active) == 1 else _sum_guidance(active) if active else None
        return self.diffpush.sample(
            mode,
            z1,
            zT,
            generators,
            steps=steps,
            sampler=sampler,
            guidance=gfn,
            frame_latents=frame_latents,
        )

    @torch.no_grad()
    def classify(self, latents: Tensor, names: Sequence[str] | None = None) -> dict[str, Tensor]:
        self._check_latents(latents, "latents")
        names = list(names) if names is not None else self.classifier_names
        idx = [self.door.index(n) for n in names]  # KeyError(name) on unknown
        p = self.door(latents.to(self.device).float())
        return {n: p[:, i] for n, i in zip(names, idx, strict=True)}

    @torch.no_grad()
    def predict_outcome(
        self,
        z1: Tensor,
        q: Tensor,
        frame_latents: Tensor | None = None,
        initial_views: Tensor | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Predicted final door angle (mean, std) [B] after executing world q [B, >=T-1, 3]
        from the state z1 (the push-outcome model; ValueError when the bundle has none).

        frame_latents [B, d_z] or [B, V, d_z]: other observations of the same object, when
        there are some: the target state's z_T (bidirectional sampling), second views. The
        door frame q is read in is then DiffPush's estimate from all of them, which locates
        the hinge better than z1 alone (0.9-1.3 cm against 1.3-1.8 cm on Table I's held-out
        episodes, z_T) and makes fewer side flips, so the prediction is closer to the
        executed outcome.

        initial_views [B, V, d_z]: other views' latents of the *initial* state z1 is one view
        of. The model predicts from each and their members form one mixture (on Table I's
        saved candidates with a second view: outcome error 0.072 against 0.078, pick 0.049
        against 0.053 rad). They locate the frame only through `frame_latents`."""
        if self.outcome is None:
            raise ValueError("this checkpoint has no push-outcome model (`dimsam train outcome`)")
        self._check_latents(z1, "z1")
        T1 = self.dims.horizon - 1
        if q.dim() != 3 or q.shape[0] != z1.shape[0] or q.shape[1] < T1 or q.shape[2] != 3:
            raise ValueError(f"q must be [{z1.shape[0]}, >={T1}, 3], got {list(q.shape)}")
        dev = self.device
        z1 = z1.to(dev).float()
        frame = None
        if frame_latents is not None:
            self._check_frame_latents(frame_latents, z1.shape[0], f"z1 has {z1.shape[0]}")
            dp = self.diffpush
            if dp.door_frame and self.outcome.frame_head is not None:
                frame = dp.predict_frame(z1, None, frame_latents.to(dev).float())
        if initial_views is None:
            return self.outcome(z1, q.to(dev).float(), frame)
        if initial_views.dim() != 3 or initial_views.shape[1] == 0:
            raise ValueError(
                f"initial_views must be [B, V>0, {self.dims.d_z}], got {list(initial_views.shape)}"
            )
        views = initial_views.to(dev).float()
        for v in views.unbind(1):
            self._check_latents(v, "initial_views", z1.shape[0])
        qf = self.outcome.door_q(z1, q.to(dev).float(), frame)  # one frame for every view
        return self.outcome.forward_views([z1, *views.unbind(1)], qf)

    def outcome_probability(
        self,
        z1: Tensor,
        q: Tensor,
        name: str,
        frame_latents: Tensor | None = None,
        initial_views: Tensor | None = None,
    ) -> Tensor:
        """P(door predicate `name` holds after executing q) [B] under the predicted outcome
        (`frame_latents`, `initial_views`: see predict_outcome)."""
        DOOR_RULES[name]  # KeyError(name) on unknown, before running the model
        mu, std = self.predict_outcome(z1, q, frame_latents, initial_views)
        return goal_probability(mu, std, name)

    @torch.no_grad()
    def collision(
        self,
        latents: Tensor,
        obstacle_pose: Tensor,
        obstacle_size: Tensor,
        frame_latents: Tensor | None = None,
    ) -> Tensor:
        """P(collision) [B]; `frame_latents` [B, d_z]: the observation each row's door frame
        is read from (PairwiseCollision's `frame_z`; default: the row's own latent)."""
        self._check_latents(latents, "latents")
        dev = self.device
        fz = None
        if frame_latents is not None:
            self._check_latents(frame_latents, "frame_latents")
            if frame_latents.shape[0] != latents.shape[0]:
                raise ValueError(
                    f"frame_latents has {frame_latents.shape[0]} rows, latents {latents.shape[0]}"
                )
            fz = frame_latents.to(dev).float()
        return self.collision_model(
            latents.to(dev).float(), obstacle_pose.to(dev).float(), obstacle_size.to(dev).float(),
            fz,
        )  # fmt: skip

    def _check_frame_latents(self, z: Tensor, rows: int, by: str = "") -> None:
        """frame_latents: [B, d_z] (one other observation) or [B, V, d_z] (V of them)."""
        d = self.dims.d_z
        if z.dim() not in (2, 3) or z.shape[-1] != d or (z.dim() == 3 and z.shape[1] == 0):
            raise ValueError(
                f"frame_latents must be [B, {d}] or [B, V>0, {d}], got {list(z.shape)}"
            )
        if z.shape[0] != rows:
            expected = by or f"{rows} generators were given"
            raise ValueError(f"frame_latents has {z.shape[0]} rows but {expected}")

    def _check_latents(self, z: Tensor, what: str, rows: int | None = None) -> None:
        if z.dim() != 2 or z.shape[-1] != self.dims.d_z:
            raise ValueError(f"{what} must be [B, {self.dims.d_z}], got {list(z.shape)}")
        if rows is not None and z.shape[0] != rows:
            raise ValueError(f"{what} has {z.shape[0]} rows but {rows} generators were given")


def _sum_guidance(fns: list):
    def fn(x: Tensor, t: Tensor, eps: Tensor) -> Tensor:
        return sum(f(x, t, eps) for f in fns)

    return fn


def _jsonable(cfg: Any) -> dict[str, Any]:
    import dataclasses

    return json.loads(json.dumps(dataclasses.asdict(cfg)))
