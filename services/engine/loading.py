"""Find, load and place model bundles (one per object type) for the engine."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import torch

from services.config import ServiceSettings

log = logging.getLogger("dimsam.engine")

MANIFEST = "manifest.json"


class CheckpointNotFound(FileNotFoundError):
    """No bundle under the configured checkpoint directory."""


def resolve_device(device: str) -> torch.device:
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("--device cuda asked for, but torch sees no CUDA device")
    return torch.device(device)


def _complete(bundle_dir: Path) -> bool:
    """False for a manifest that says ``"complete": false`` (training still writing it)."""
    try:
        manifest = json.loads((bundle_dir / MANIFEST).read_text())
    except (OSError, ValueError):
        return True  # let the loader report the real problem
    return not (isinstance(manifest, dict) and manifest.get("complete") is False)


def find_bundle_dirs(root: Path) -> list[Path]:
    """``root`` itself when it holds a manifest, else its subfolders that do."""
    root = Path(root)
    if (root / MANIFEST).is_file():
        found = [root]
    elif root.is_dir():
        found = sorted(p for p in root.iterdir() if (p / MANIFEST).is_file())
    else:
        found = []
    incomplete = [p for p in found if not _complete(p)]
    if incomplete:
        raise CheckpointNotFound(
            f"checkpoint(s) {[str(p) for p in incomplete]} are incomplete (manifest says "
            '"complete": false: training has not finished writing them); finish training, '
            "or pass --random-init for an untrained bundle (tests and development only)"
        )
    if found:
        return found
    raise CheckpointNotFound(
        f"no model checkpoint at {root} (expected {root}/{MANIFEST} or {root}/<object_type>/"
        f"{MANIFEST}); train and export one, point DIMSAM_CHECKPOINTS / --checkpoints at it, "
        "or pass --random-init for an untrained bundle (tests and development only)"
    )


def _object_type(bundle: Any, fallback: str) -> str:
    value = getattr(bundle, "object_type", None)
    return str(value) if value else fallback


def load_bundles(settings: ServiceSettings) -> tuple[dict[str, Any], torch.device]:
    """Load every served bundle on the resolved device; {object_type: bundle}."""
    from services.models.bundle import ModelBundle

    device = resolve_device(settings.device)
    if settings.torch_threads:
        torch.set_num_threads(settings.torch_threads)
    bundles: dict[str, Any] = {}
    if settings.random_init:
        bundle = ModelBundle.random_init(
            settings.random_dims,
            settings.random_seed,
            object_type=settings.object_type,
            size=settings.random_size,
        )
        bundle = _to_device(bundle, device).set_backend(settings.backend)
        bundles[settings.object_type] = bundle
        log.warning("serving an UNTRAINED random-init bundle (dims %s)", settings.random_dims)
        return bundles, device
    for path in find_bundle_dirs(settings.checkpoints):
        bundle = ModelBundle.from_pretrained(path, device=device).set_backend(settings.backend)
        bundles[_object_type(bundle, path.name)] = bundle
        log.info(
            "loaded %s from %s (version %s)",
            _object_type(bundle, path.name),
            path,
            getattr(bundle, "version", "?"),
        )
    return bundles, device


def _to_device(bundle: Any, device: torch.device) -> Any:
    if device.type == "cpu":
        return bundle
    mover = getattr(bundle, "to", None)
    if callable(mover):
        moved = mover(device)
        return bundle if moved is None else moved
    raise RuntimeError("this ModelBundle cannot be moved to another device")
