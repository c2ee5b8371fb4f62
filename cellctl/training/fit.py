"""One training loop for every model: mini-batches, AdamW, early stopping on validation.

Early stopping on a held-out split is the remedy the probe found for the small-data regime
(a fixed number of steps on 50 samples memorised the noise): the weights of the epoch with
the lowest validation loss are kept.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn
from tqdm import tqdm


@dataclass
class FitOptions:
    lr: float = 3e-3
    weight_decay: float = 1e-2
    batch_size: int = 32
    max_epochs: int = 300
    max_steps: int = 800
    patience: int = 20          # epochs without a better validation loss before stopping
    min_epochs: int = 5
    # ... and at least this many optimiser steps: at 50 samples an epoch is 2 steps, and 20
    # epochs of patience stopped the fit after ~40 steps, before it had learned anything
    patience_steps: int = 0


@dataclass
class Curve:
    name: str
    train: list[float] = field(default_factory=list)
    val: list[float] = field(default_factory=list)
    best_epoch: int = -1
    best_val: float = float("inf")

    def to_dict(self) -> dict:
        return {"name": self.name, "train": self.train, "val": self.val,
                "best_epoch": self.best_epoch, "best_val": self.best_val}


def fit(module: nn.Module, train_loss: Callable[[np.ndarray], torch.Tensor],
        val_loss: Callable[[], float], n_train: int, opts: FitOptions,
        rng: np.random.Generator, name: str, progress: bool = True) -> Curve:
    """Train `module`'s trainable parameters; leave it at its best validation epoch."""
    params = [p for p in module.parameters() if p.requires_grad]
    # foreach: one multi-tensor update instead of a Python loop over the parameters; the
    # same values to the bit (fused=True is not: its arithmetic order differs)
    optim = torch.optim.AdamW(params, lr=opts.lr, weight_decay=opts.weight_decay,
                              foreach=True)
    curve = Curve(name)
    best_state = copy.deepcopy(module.state_dict())
    steps_per_epoch = max(1, int(np.ceil(n_train / opts.batch_size)))
    epochs = max(opts.min_epochs, min(opts.max_epochs, opts.max_steps // steps_per_epoch))
    patience = max(opts.patience, int(np.ceil(opts.patience_steps / steps_per_epoch)))
    bar = tqdm(range(epochs), desc=f"training {name}", unit="epoch", disable=not progress,
               leave=False)
    for epoch in bar:
        module.train()
        order = rng.permutation(n_train)
        total, count = 0.0, 0
        for start in range(0, n_train, opts.batch_size):
            idx = order[start:start + opts.batch_size]
            loss = train_loss(idx)
            optim.zero_grad(set_to_none=True)
            loss.backward()
            optim.step()
            total += float(loss.detach()) * len(idx)
            count += len(idx)
        module.eval()
        with torch.no_grad():
            val = float(val_loss())
        curve.train.append(total / max(count, 1))
        curve.val.append(val)
        if val < curve.best_val:
            curve.best_val, curve.best_epoch = val, epoch
            best_state = copy.deepcopy(module.state_dict())
        bar.set_postfix(train=f"{curve.train[-1]:.3f}", val=f"{val:.3f}")
        if epoch - curve.best_epoch >= patience and epoch + 1 >= opts.min_epochs:
            break
    bar.close()
    module.load_state_dict(best_state)
    module.eval()
    return curve


def rows(x: torch.Tensor, idx: np.ndarray) -> torch.Tensor:
    """x[idx] for a numpy index: index_select takes about a third of the time of indexing
    with the numpy array (a mini-batch of patches is megabytes), with the same values."""
    return x.index_select(0, torch.from_numpy(np.asarray(idx, np.int64)))


def batched(fn: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor,
            batch: int = 256) -> torch.Tensor:
    if len(x) == 0:
        return torch.zeros(0)
    return torch.cat([fn(x[i:i + batch]) for i in range(0, len(x), batch)])
