"""Collision models side by side on a dataset's collision labels, per obstacle kind.

`dimsam eval collision --data DIR`: every label of DIR/<split> (held-out assets by default)
is scored by each model named, on the latents of the checkpoint's frozen encoder (the ones
the service computes); reported per obstacle kind (door_sweep, around, cavity;
sim/dataset/FORMAT.md) and over all labels: accuracy, precision and recall at P > 0.5,
AUROC, count and positive rate.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from services.models.collision import PairwiseCollision
from services.models.encoder import PointNet2Encoder
from services.training.context import encode_clouds
from services.training.data import COLLISION_KINDS, load_collision
from services.training.loop import to_tensor
from services.training.stages.collision import predict, report_by_kind


def run(
    data_dir: Path,
    models: dict[str, Path],
    encoder_dir: Path,
    split: str = "heldout",
) -> dict[str, Any]:
    """{"split", "n", "encode_s", "models": {name: report_by_kind}} for each collision
    component directory in `models`, on the labels of `data_dir/split`."""
    cd = load_collision(data_dir, split)
    if cd is None or not len(cd):
        raise ValueError(f"no collision labels under {Path(data_dir) / split}")
    dev = torch.device("cpu")
    t0 = time.time()
    enc = PointNet2Encoder.from_pretrained(encoder_dir, dev)
    z = to_tensor(encode_clouds(enc, cd.clouds), dev)
    enc_s = time.time() - t0
    kind = cd.kind if cd.kind is not None else np.zeros(len(cd), np.int64)
    res: dict[str, Any] = {
        "data": str(data_dir),
        "split": split,
        "n": len(cd),
        "encoder": str(encoder_dir),
        "encode_s": round(enc_s, 1),
        "models": {},
    }
    for name, path in models.items():
        model = PairwiseCollision.from_pretrained(path, dev)
        res["models"][name] = {
            "path": str(path),
            **report_by_kind(predict(model, z, cd), cd.label, kind),
        }
    return res


def _f(v: float, pct: bool = True) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{100 * v:.1f}" if pct else f"{v:.3f}"


def format_table(res: dict[str, Any]) -> str:
    """One row per (obstacle kind, model): n, positive %, accuracy %, AUROC, precision %,
    recall %."""
    w = max(5, *(len(n) for n in res["models"]))
    lines = [
        f"{res['split']} collision labels of {res['data']} ({res['n']}), latents of "
        f"{res['encoder']}",
        f"{'kind':11s} {'model':{w}s} {'n':>6s} {'pos %':>6s} {'acc %':>6s} {'AUROC':>6s} "
        f"{'prec %':>6s} {'rec %':>6s}",
    ]
    for k in (*COLLISION_KINDS, "all"):
        for name, r in res["models"].items():
            if k not in r:
                continue
            m = r[k]
            lines.append(
                f"{k:11s} {name:{w}s} {m['n']:6d} {_f(m['positive_rate']):>6s} "
                f"{_f(m['accuracy']):>6s} {_f(m['auroc'], False):>6s} "
                f"{_f(m['precision']):>6s} {_f(m['recall']):>6s}"
            )
    return "\n".join(lines)
