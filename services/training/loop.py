"""A small resumable training loop: AdamW, warmup + cosine LR, progress bar, seeded batches.

Resume state (weights, optimiser moments, step, RNG) is written as safetensors + JSON under
``state_dir`` every ``save_every`` steps; re-running the same command continues from there.
Under torchrun the same loop runs data-parallel (services/training/distributed.py).
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch import Tensor, nn
from tqdm import tqdm

from services.training import distributed


def pick_device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def to_tensor(x: np.ndarray, dev: torch.device) -> Tensor:
    """A numpy array on `dev` (made contiguous first: slices of the datasets often are not)."""
    return torch.from_numpy(np.ascontiguousarray(x)).to(dev)


def _save_state(
    d: Path,
    model: nn.Module,
    opt: torch.optim.Optimizer,
    step: int,
    gen: torch.Generator,
    extra: dict,
    ema: dict[str, Tensor] | None = None,
) -> None:
    d.mkdir(parents=True, exist_ok=True)
    tensors = {f"model.{k}": v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    for k, v in (ema or {}).items():
        tensors[f"ema.{k}"] = v.detach().cpu().contiguous()
    osd = opt.state_dict()
    for pid, st in osd["state"].items():
        for k, v in st.items():
            t = v if isinstance(v, Tensor) else torch.tensor(v)
            tensors[f"opt.{pid}.{k}"] = t.detach().cpu().contiguous()
    tensors["rng"] = gen.get_state()
    tmp = d / "state.safetensors.tmp"
    save_file(tensors, str(tmp))
    tmp.replace(d / "state.safetensors")
    meta = {
        "step": step,
        "param_groups": osd["param_groups"],
        "extra": extra,
        "signature": state_signature(model),
    }
    (d / "state.json").write_text(json.dumps(meta))


def state_signature(model: nn.Module) -> str:
    """Names and shapes of a model's state: a resume state of another architecture is stale."""
    items = sorted((k, list(v.shape)) for k, v in model.state_dict().items())
    return hashlib.sha256(json.dumps(items).encode()).hexdigest()[:16]


def _load_state(
    d: Path,
    model: nn.Module,
    opt: torch.optim.Optimizer,
    gen: torch.Generator,
    ema: dict[str, Tensor] | None = None,
) -> tuple[int, dict]:
    meta = json.loads((d / "state.json").read_text())
    t = load_file(str(d / "state.safetensors"))
    model.load_state_dict({k[6:]: v for k, v in t.items() if k.startswith("model.")})
    if ema is not None:
        for k in ema:
            # a state saved without EMA restarts the average from the current weights
            src = t.get(f"ema.{k}", t.get(f"model.{k}"))
            if src is not None:
                ema[k].copy_(src)
    state: dict[int, dict[str, Tensor]] = {}
    for k, v in t.items():
        if k.startswith("opt."):
            _, pid, name = k.split(".", 2)
            state.setdefault(int(pid), {})[name] = v
    opt.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
    gen.set_state(t["rng"])
    return int(meta["step"]), meta.get("extra", {})


def fit(
    model: nn.Module,
    loss_fn: Callable[[torch.Generator], Tensor | distributed.LossTerms],
    steps: int,
    lr: float = 1e-3,
    seed: int = 0,
    state_dir: str | Path | None = None,
    desc: str = "train",
    save_every: int = 500,
    weight_decay: float = 0.0,
    warmup: int = 100,
    time_budget_s: float | None = None,
    progress: bool = True,
    ema_decay: float | None = None,
) -> dict[str, Any]:
    """Minimise ``loss_fn(generator)`` for ``steps`` steps; returns training metrics.

    With ``ema_decay`` an exponential moving average of the parameters is kept (warmed up as
    min(decay, (1 + s) / (10 + s))) and copied into the model at the end, as Diffuser samples
    with its EMA weights.

    Under a process group (`distributed.init_from_env`) the model trains data-parallel: a
    `LossTerms` loss evaluates this rank's block of the global batch, gradients are
    averaged, and only rank 0 writes resume state and shows progress.
    """
    dinfo = distributed.info()
    gen = torch.Generator().manual_seed(seed)
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=weight_decay)
    named = dict(model.named_parameters())
    ema_w = {k: p.detach().clone() for k, p in named.items()} if ema_decay else None

    def lr_at(s: int) -> float:
        if s < warmup:
            return lr * (s + 1) / warmup
        return lr * (
            0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * (s - warmup) / max(1, steps - warmup)))
        )

    start, extra = 0, {"losses": []}
    sd = Path(state_dir) if state_dir else None
    if sd and (sd / "state.json").exists():
        sig = json.loads((sd / "state.json").read_text()).get("signature")
        if sig == state_signature(model):
            start, extra = _load_state(sd, model, opt, gen, ema_w)
        else:
            # e.g. left over from a run with other network sizes: start over, never crash
            tqdm.write(f"{desc}: ignoring resume state of another architecture in {sd}")
    if distributed.agree(start) != start:
        raise RuntimeError(
            f"{desc}: rank {dinfo.rank} resumes at step {start}, rank 0 elsewhere: every rank "
            f"must see the same resume state ({sd}; a shared filesystem)"
        )
    step_fn = distributed.loss_step(model)
    model.train()
    t0 = time.time()
    ema = None
    bar = tqdm(
        range(start, steps),
        desc=desc,
        initial=start,
        total=steps,
        disable=not (progress and dinfo.is_main),
        mininterval=2.0,
    )
    step = start
    for step in bar:
        for g in opt.param_groups:
            g["lr"] = lr_at(step)
        loss, value = step_fn(loss_fn, gen)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        if ema_w is not None and ema_decay:
            dec = min(ema_decay, (1 + step) / (10 + step))
            with torch.no_grad():
                for k, p in named.items():
                    ema_w[k].lerp_(p.detach(), 1 - dec)
        v = float(value)
        ema = v if ema is None else 0.98 * ema + 0.02 * v
        if step % 50 == 0:
            bar.set_postfix(loss=f"{ema:.4f}")
            extra["losses"].append([step, ema])
        if sd and dinfo.is_main and (step + 1) % save_every == 0:
            _save_state(sd, model, opt, step + 1, gen, extra, ema_w)
        # rank 0's clock decides, or the ranks would stop at different steps and hang
        if time_budget_s is not None and distributed.agree(time.time() - t0 > time_budget_s):
            break
    done = step + 1 if start < steps else start
    if sd and dinfo.is_main:
        _save_state(sd, model, opt, done, gen, extra, ema_w)
    if ema_w is not None:
        with torch.no_grad():
            for k, p in named.items():
                p.copy_(ema_w[k])
    model.eval()
    return {
        "ema_decay": ema_decay,
        "steps": done,
        "final_loss_ema": ema,
        "train_seconds": round(time.time() - t0, 1),
        "loss_curve": extra["losses"][-20:],
    }


def without_loss_curve(m: dict[str, Any]) -> dict[str, Any]:
    """`fit`'s metrics less the loss curve, for models whose record keeps only the result."""
    return {k: v for k, v in m.items() if k != "loss_curve"}
