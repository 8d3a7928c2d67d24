"""Checkpoint helpers: safetensors weights + JSON config, sha256-verified, never pickle.

Every model class derives from :class:`PretrainedMixin` and declares ``config_class`` (a
dataclass) and ``kind``. ``save_pretrained(dir)`` writes ``config.json`` (config, kind,
sha256 of the weights file) and ``model.safetensors``; ``from_pretrained(dir)`` re-computes
the sha256 and refuses a mismatch.

Config defaults are the shipped model's configuration (checkpoints/microwave), so
``SomeConfig()`` is what ships. A config.json records ``config_format``; it says what a field
missing from its ``config`` (one added to the dataclass after the file was written) means:

- format 1 (files without the key): the default the field had before the defaults were made
  the shipped model's (each config class's ``FORMAT1_DEFAULTS``; fields it does not list kept
  their default), so files written then keep loading into the same model;
- format 2: the dataclass default.

A later change of a default that files may rely on needs a new format and its own table.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import torch
from safetensors.torch import load_file, save, save_file

WEIGHTS_NAME = "model.safetensors"
CONFIG_NAME = "config.json"
CONFIG_FORMAT = 2  # see the module docstring


class ChecksumError(RuntimeError):
    """Raised when a weights file does not match the checksum recorded beside it."""


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _clean_state(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu().contiguous().clone() for k, v in module.state_dict().items()}


def state_sha256(module: torch.nn.Module) -> str:
    """sha256 of the safetensors serialisation of a module's state (what save would write)."""
    return hashlib.sha256(save(_clean_state(module))).hexdigest()


def config_to_dict(cfg: Any) -> dict[str, Any]:
    return dataclasses.asdict(cfg)


def config_from_dict(cls: type, data: dict[str, Any], config_format: int = CONFIG_FORMAT) -> Any:
    """The config dataclass `cls` from a config.json's ``config`` written in `config_format`:
    fields it lacks take that format's defaults, keys `cls` does not know are ignored."""
    if not 1 <= config_format <= CONFIG_FORMAT:
        raise ValueError(
            f"config format {config_format} is not one this code reads (1..{CONFIG_FORMAT})"
        )
    names = {f.name for f in dataclasses.fields(cls)}
    given = {k: v for k, v in data.items() if k in names}
    if config_format == 1:
        given = {**getattr(cls, "FORMAT1_DEFAULTS", {}), **given}
    return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in given.items()})


M = TypeVar("M", bound="PretrainedMixin")


class PretrainedMixin:
    config_class: ClassVar[type]
    kind: ClassVar[str]

    cfg: Any
    # the configuration as its config.json holds it (set by save / load; None: not yet)
    saved_config: dict[str, Any] | None = None

    def save_pretrained(self, path: str | Path, extra: dict[str, Any] | None = None) -> str:
        """Write config.json + model.safetensors under ``path``; returns the weights sha256.

        In a torch.distributed group only rank 0 writes (the ranks hold the same weights);
        the others return the sha256 the file has."""
        path = Path(path)
        assert isinstance(self, torch.nn.Module)
        if torch.distributed.is_available() and torch.distributed.is_initialized():
            if torch.distributed.get_rank() != 0:
                self.saved_config = config_to_dict(self.cfg)
                return state_sha256(self)
        path.mkdir(parents=True, exist_ok=True)
        save_file(_clean_state(self), str(path / WEIGHTS_NAME))
        digest = sha256_file(path / WEIGHTS_NAME)
        # what the bundle version's config digest reads (as saved, see ModelBundle)
        self.saved_config = config_to_dict(self.cfg)
        meta = {
            "kind": self.kind,
            "class": type(self).__name__,
            "config": self.saved_config,
            "config_format": CONFIG_FORMAT,
            "sha256": digest,
            "extra": extra or {},
        }
        (path / CONFIG_NAME).write_text(json.dumps(meta, indent=2, sort_keys=True))
        return digest

    @classmethod
    def from_pretrained(
        cls: type[M],
        path: str | Path,
        device: str | torch.device = "cpu",
        sha256: str | None = None,
    ) -> M:
        """Load and verify; ``sha256`` (e.g. from a bundle manifest) must match too when given."""
        path = Path(path)
        meta = json.loads((path / CONFIG_NAME).read_text())
        if meta.get("kind") != cls.kind:
            raise ValueError(f"{path}: checkpoint kind {meta.get('kind')!r}, expected {cls.kind!r}")
        digest = sha256_file(path / WEIGHTS_NAME)
        for expected in (meta.get("sha256"), sha256):
            if expected is not None and expected != digest:
                raise ChecksumError(
                    f"{path / WEIGHTS_NAME}: sha256 {digest} does not match recorded {expected}"
                )
        cfg = config_from_dict(cls.config_class, meta["config"], meta.get("config_format", 1))
        model = cls(cfg)  # type: ignore[call-arg]
        # the config as written: fields added to the dataclass later do not change a saved
        # checkpoint's version
        model.saved_config = meta["config"]
        assert isinstance(model, torch.nn.Module)
        state = load_file(str(path / WEIGHTS_NAME), device="cpu")
        model.load_state_dict(state, strict=True)
        model.to(device)
        model.eval()
        return model  # type: ignore[return-value]

    def num_parameters(self) -> int:
        assert isinstance(self, torch.nn.Module)
        return sum(p.numel() for p in self.parameters())
