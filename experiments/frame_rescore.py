"""Rescore saved Table I candidates in other door frames (no execution).

The push-outcome model was trained on waypoints in the *true* door frame; at inference it
reads them in an estimated one. `dimsam eval ranking --save F` keeps every candidate of an
episode together with its executed outcome, z_1, z_T and the simulator's frame, so the choice
Table I would make can be recomputed for any frame:

- `z1`: the outcome model's own head on z_1 (the frame Table I read before
  docs/decisions/0003);
- `joint`: DiffPush's head on (z_1, z_T), what Table I uses
  (`predict_outcome(z1, q, frame_latents=zT)`);
- `true`: the simulator's frame, the bound a better frame estimate could approach.

Each row reports the Table I pick's error against the true target, the outcome model's error
on all candidates, and the hinge-origin error of the frame; the paired comparison counts the
episodes where `joint` picks better or worse than `z1`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from experiments.common import mean_se
from planner_client.samplers import expected_error_score
from services.models.bundle import ModelBundle
from services.models.door_frame import Frame, to_door
from sim.perception.clearance import pick_by_clearance

FRAMES = ("z1", "joint", "true")
NEEDED = ("qs", "final", "clearance", "thetaT", "aT", "z1", "zT", "hinge_origin", "hinge_basis")


def load_saved(path: Path) -> dict[str, np.ndarray]:
    """A Table I audit npz, checked for what rescoring needs (format 2 and later)."""
    d = dict(np.load(path))
    missing = [k for k in NEEDED if k not in d]
    if missing:
        raise ValueError(
            f"{path}: missing {', '.join(missing)}; rescoring needs a Table I audit saved with "
            "format_version >= 2 (`dimsam eval ranking --save F`, without --goal)"
        )
    if "branch" in d and d["branch"].any():
        # its picks pooled a reflected reading this rescoring does not redo
        raise ValueError(
            f"{path}: saved with --mirror; rescoring scores the observed reading alone, so "
            "save the audit with --no-mirror"
        )
    return d


def _frames(bundle: ModelBundle, d: dict[str, np.ndarray]) -> dict[str, Frame]:
    z1, zT = torch.from_numpy(d["z1"]).float(), torch.from_numpy(d["zT"]).float()
    oc, dp = bundle.outcome, bundle.diffpush
    if oc is None or oc.frame_head is None or not dp.door_frame:
        raise ValueError("rescoring needs door-frame DiffPush and push-outcome models")
    with torch.no_grad():
        return {
            "z1": oc.frame_head(z1),
            "joint": dp.predict_frame(z1, zT),
            "true": (
                torch.from_numpy(d["hinge_origin"]).float(),
                torch.from_numpy(d["hinge_basis"]).float(),
            ),
        }


def rescore_file(bundle: ModelBundle, d: dict[str, np.ndarray]) -> dict[str, dict[str, Any]]:
    """Per frame: Table I's pick error [n], the outcome model's error on every candidate and
    the frame's hinge-origin error."""
    n, k = d["final"].shape
    T1 = bundle.dims.horizon - 1
    z1 = torch.from_numpy(d["z1"]).float().repeat_interleave(k, 0)
    q = torch.from_numpy(d["qs"][:, :, :T1]).float().flatten(0, 1)
    t = d["thetaT"]
    out: dict[str, dict[str, Any]] = {}
    true_o = d["hinge_origin"]
    for name, (o, b) in _frames(bundle, d).items():
        frame = (o.repeat_interleave(k, 0), b.repeat_interleave(k, 0))
        with torch.no_grad():
            mu, std = bundle.outcome.forward_frame(z1, to_door(q, frame))  # type: ignore[union-attr]
        mu, std = mu.view(n, k).numpy(), std.view(n, k).numpy()
        score = expected_error_score(mu, std, d["aT"][:, None])
        # the audit's start test: the decoded surface too when it read one
        sc = d.get("surface_clearance")
        pick = [
            pick_by_clearance(d["clearance"][i], score[i], None if sc is None else sc[i])
            for i in range(n)
        ]
        out[name] = {
            "pick_err": np.abs(d["final"][np.arange(n), pick] - t),
            "outcome_mae": float(np.abs(mu - d["final"]).mean()),
            "origin_err_m": float(np.linalg.norm(o.numpy() - true_o, axis=1).mean()),
        }
    return out


def run(bundle: ModelBundle, paths: list[Path]) -> dict[str, Any]:
    if not paths:
        raise ValueError("give at least one saved audit (`dimsam eval ranking --save F`)")
    files, errs = [], {f: [] for f in FRAMES}
    for p in paths:
        r = rescore_file(bundle, load_saved(p))
        files.append(
            {
                "file": str(p),
                **{
                    f: {
                        "pick_error": float(r[f]["pick_err"].mean()),
                        "outcome_mae": r[f]["outcome_mae"],
                        "origin_error_m": r[f]["origin_err_m"],
                    }
                    for f in FRAMES
                },
            }
        )
        for f in FRAMES:
            errs[f].append(r[f]["pick_err"])
    e = {f: np.concatenate(v) for f, v in errs.items()}
    diff = e["joint"] - e["z1"]
    m, se = mean_se(diff)
    return {
        "table": "Table I candidates rescored in other door frames",
        "episodes": int(len(diff)),
        "files": files,
        "pick_error": {f: mean_se(v)[0] for f, v in e.items()},
        "joint_vs_z1": {
            "mean_diff": m,
            "stderr": se,
            "better": int((diff < -1e-3).sum()),
            "worse": int((diff > 1e-3).sum()),
        },
    }


def format_table(res: dict[str, Any]) -> str:
    lines = [
        f"Table I picks rescored in other door frames ({res['episodes']} episodes)",
        f"{'file':40s} " + " ".join(f"{f + ' pick / mae / origin':>28s}" for f in FRAMES),
    ]
    for r in res["files"]:
        cells = [
            f"{r[f]['pick_error']:8.4f} {r[f]['outcome_mae']:7.4f} "
            f"{100 * r[f]['origin_error_m']:5.1f} cm"
            for f in FRAMES
        ]
        lines.append(f"{Path(r['file']).name[-40:]:40s} " + " ".join(f"{c:>28s}" for c in cells))
    pe = res["pick_error"]
    lines.append("mean pick error: " + ", ".join(f"{f} {pe[f]:.4f}" for f in FRAMES))
    j = res["joint_vs_z1"]
    lines.append(
        f"joint - z1: {j['mean_diff']:+.4f} ± {j['stderr']:.4f} rad, better in {j['better']}, "
        f"worse in {j['worse']} episodes"
    )
    return "\n".join(lines)
