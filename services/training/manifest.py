"""The checkpoint's `manifest.json`: which components are trained, their checksums, configs
and metrics, and whether the bundle is complete (refreshed after every stage)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Any

from services.models.bundle import (
    BUNDLE_FORMAT,
    COMPONENTS,
    MANIFEST,
    REQUIRED,
    bundle_version,
    digest_config,
)
from services.models.checkpoint import CONFIG_NAME, sha256_file
from shared_schemas import ModelDims


def git_commit() -> str | None:
    try:
        r = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        return r.stdout.strip() or None if r.returncode == 0 else None
    except Exception:
        return None


def read_extra(d: Path) -> dict[str, Any]:
    """The `extra` record (metrics, ...) a component directory's config.json holds."""
    return json.loads((d / CONFIG_NAME).read_text()).get("extra", {})


def write_manifest(
    out: Path, dims: ModelDims, data_sha: str | None, object_type: str = "microwave"
) -> dict:
    entries, checksums, configs, metrics = {}, {}, {}, {"components": {}}
    for name, klass in COMPONENTS.items():
        d = out / name
        if not (d / CONFIG_NAME).exists():
            continue
        digest = sha256_file(d / "model.safetensors")
        entries[name] = {"kind": klass.kind, "path": name, "sha256": digest}
        checksums[name] = digest
        configs[name] = digest_config(json.loads((d / CONFIG_NAME).read_text())["config"])
        metrics["components"][name] = read_extra(d).get("metrics", {})
    manifest = {
        "format": BUNDLE_FORMAT,
        "object_type": object_type,
        "version": bundle_version(object_type, checksums, configs),
        "dims": dims.model_dump(),
        "models": entries,
        "data_manifest_sha256": data_sha,
        "commit": git_commit(),
        "metrics": metrics,
        "complete": all(n in entries for n in REQUIRED),
    }
    (out / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=True))
    return manifest
