"""Table III: the microwave tasks planned and executed, each row over seeded runs.

Rows are (task, sampling): the paper's Close, Close c*, Stow-Close, Stow-Close c*,
Stow-Close-B c*, and the one it lacks, Stow-Close-B with rejection sampling. Per row:
#actions (Move / Stow / Push, mean over solved runs), PSR (solved / runs), ESR (executions
reaching the goal / solved runs: the first plan's, open loop as in the paper), the success
after looking again and re-planning (closed loop, over solved runs), median and p90 planning
time of the first plan, stream and sampler calls.
Episodes only loop here: `experiments.tamp.run_episode` plans and executes each one.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from experiments.tamp import TampConfig, run_episode
from shared_schemas.client import SamplerClientBase

ROWS: tuple[tuple[str, str, str], ...] = (
    ("Close", "close", "rejection"),
    ("Close c*", "close", "conditional"),
    ("Stow-Close", "stow-close", "rejection"),
    ("Stow-Close c*", "stow-close", "conditional"),
    ("Stow-Close-B c*", "stow-close-b", "conditional"),
    ("Stow-Close-B", "stow-close-b", "rejection"),
)
PAPER = {  # #actions, PSR, ESR (Table III of the paper)
    "Close": (1.93, 1.00, 0.60),
    "Close c*": (1.93, 1.00, 0.87),
    "Stow-Close": (1.93, 0.93, 0.71),
    "Stow-Close c*": (2.00, 1.00, 1.00),
    "Stow-Close-B c*": (4.00, 0.87, 1.00),
}


@dataclass(frozen=True)
class Table3Config:
    runs: int = 15
    seed: int = 0  # run k of every row uses task seed `seed + k`
    rows: tuple[str, ...] = tuple(r[0] for r in ROWS)
    max_time: float = 120.0
    out: Path | None = None  # PNGs of one plan per task (and per-run rows as JSON)
    replans: int = TampConfig.replans  # looks and re-plans after the first execution

    def __post_init__(self) -> None:
        known = [r[0] for r in ROWS]
        bad = [r for r in self.rows if r not in known]
        if bad:
            raise ValueError(f"unknown rows {bad}; expected some of {known}")
        if self.runs < 1:
            raise ValueError(f"runs must be >= 1, got {self.runs}")


def stream_seconds_mean(rows: list[dict[str, Any]]) -> dict[str, float]:
    """Each stream's mean wall time over the runs (s), the slowest first."""
    per = [r["plan"]["stats"].get("stream_seconds", {}) for r in rows]
    names = {k for p in per for k in p}
    means = {k: round(float(np.mean([p.get(k, 0.0) for p in per])), 2) for k in names}
    return dict(sorted(means.items(), key=lambda kv: -kv[1]))


def summarize(name: str, rows: list[dict[str, Any]]) -> dict[str, Any]:
    solved = [r for r in rows if r["planned"]]
    times = [r["plan"]["planning_time_s"] for r in rows]
    ok = [r for r in solved if r.get("executed")]
    looped = [r for r in solved if r.get("success")]
    calls = [sum(r["plan"]["stats"]["stream_calls"].values()) for r in rows]
    sampler = [r["plan"]["sampler"]["requests"] for r in rows]
    return {
        "row": name,
        "runs": len(rows),
        "actions": float(np.mean([r["plan"]["high_level_actions"] for r in solved]))
        if solved
        else None,
        "psr": len(solved) / len(rows),
        "esr": len(ok) / len(solved) if solved else None,
        "esr_replanning": len(looped) / len(solved) if solved else None,
        "replans_mean": float(np.mean([r.get("closed_loop", {}).get("replans", 0) for r in solved]))
        if solved
        else None,
        "planning_s_median": float(np.median(times)),
        "planning_s_p90": float(np.percentile(times, 90)),
        "stream_calls_mean": float(np.mean(calls)),
        "sampler_requests_mean": float(np.mean(sampler)),
        "sampler_s_mean": float(np.mean([r["plan"]["sampler"]["seconds"] for r in rows])),
        "stream_s_mean": stream_seconds_mean(rows),
        "paper": PAPER.get(name),
        "failures": [
            {
                "seed": r["seed"],
                "status": r["plan"]["status"],
                "judgement": r.get("execution", {}).get("judgement"),
                "after_replanning": r.get("closed_loop", {}).get("judgement"),
            }
            for r in rows
            if not r.get("success")
        ],  # fmt: skip
    }


def run(
    client: SamplerClientBase,
    cfg: Table3Config,
    progress: Callable[[str, int, int], None] | None = None,
) -> dict[str, Any]:
    """Every selected row over cfg.runs seeds; a GIF of each task's first executed plan when
    cfg.out is set."""
    table = []
    episodes: dict[str, list[dict[str, Any]]] = {}
    drawn: set[str] = set()
    for name, task, sampling in ROWS:
        if name not in cfg.rows:
            continue
        rows = []
        for k in range(cfg.runs):
            if progress is not None:
                progress(name, k, cfg.runs)
            gif = None
            if cfg.out is not None and task not in drawn:
                gif = str(cfg.out / f"{task}_{sampling}_seed{cfg.seed + k}.gif")
            row = run_episode(client, TampConfig(task=task, seed=cfg.seed + k,
                                                 sampling=sampling, max_time=cfg.max_time,
                                                 gif=gif, replans=cfg.replans))  # fmt: skip
            if gif is not None and row.get("execution", {}).get("gif"):
                drawn.add(task)
            rows.append(row)
        episodes[name] = rows
        table.append(summarize(name, rows))
    return {"config": {"runs": cfg.runs, "seed": cfg.seed, "max_time": cfg.max_time,
                       "replans": cfg.replans},
            "table": table, "episodes": episodes}  # fmt: skip


def markdown(result: dict[str, Any]) -> str:
    head = ("| row | #actions | PSR | ESR | ESR re-planning (re-plans) | planning s, median / "
            "p90 | stream calls | sampler requests | paper #actions / PSR / ESR |")  # fmt: skip
    lines = [head, "|---|---|---|---|---|---|---|---|---|"]
    for r in result["table"]:
        paper = "-" if r["paper"] is None else " / ".join(f"{v:.2f}" for v in r["paper"])
        act = "-" if r["actions"] is None else f"{r['actions']:.2f}"
        esr = "-" if r["esr"] is None else f"{r['esr']:.2f}"
        loop = "-"
        if r["esr_replanning"] is not None:
            loop = f"{r['esr_replanning']:.2f} ({r['replans_mean']:.1f})"
        lines.append(
            f"| {r['row']} | {act} | {r['psr']:.2f} | {esr} | {loop} | "
            f"{r['planning_s_median']:.0f} / "
            f"{r['planning_s_p90']:.0f} | {r['stream_calls_mean']:.0f} | "
            f"{r['sampler_requests_mean']:.0f} | {paper} |"
        )
    return "\n".join(lines)
