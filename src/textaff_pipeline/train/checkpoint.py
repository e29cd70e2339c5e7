"""The checkpoint folder of a training run.

    CKPT/checkpoint.pt   model + optimiser + scaler state, step, epoch, batch within the epoch,
                         the epoch's running loss sums, the RNG states (torch, CUDA, numpy,
                         python), the training config and the model spec, the metrics history;
                         written atomically (a crash leaves the previous one)
    CKPT/best.pt         the weights of the epoch with the lowest validation loss so far, with the
                         spec, config, encoding, frame size, epoch, step and its validation figures
                         (no optimiser: for `predict --weights best`, not for resuming)
    CKPT/model.json      the model spec and training config, readable
    CKPT/metrics.jsonl   one line per finished epoch (rewritten from the history each epoch)
    CKPT/tokenizer/      a pretrained model's tokenizer (save_pretrained), when it has one

checkpoint.pt holds tensors and plain Python values only, and is read with
`torch.load(weights_only=True)`: loading a checkpoint runs no pickled code.
"""

from __future__ import annotations

import json
import random
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch

from ..io.atomic import atomic_path, write_json, write_text

__all__ = ["BEST", "CHECKPOINT", "FORMAT", "WEIGHTS", "load_checkpoint", "restore_rng", "rng_state", "save_best",
           "save_checkpoint", "write_metrics"]

CHECKPOINT = "checkpoint.pt"
BEST = "best.pt"
WEIGHTS = {"last": CHECKPOINT, "best": BEST}  # what `predict --weights` loads
FORMAT = "textaff-train-checkpoint/1"


def rng_state() -> dict[str, Any]:
    # legacy=True is the default; numpy's stub types the no-argument call as the dict form, which
    # only a non-MT19937 generator gives: the global one's state is the 5-tuple
    np_state = np.random.get_state(legacy=True)
    assert isinstance(np_state, tuple)
    return {
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "numpy": [np_state[0], np_state[1].tolist(), int(np_state[2]), int(np_state[3]), float(np_state[4])],
        "python": random.getstate(),
    }


def restore_rng(state: Mapping[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    if state.get("cuda") and torch.cuda.is_available() and len(state["cuda"]) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all(state["cuda"])
    n = state["numpy"]
    np.random.set_state((n[0], np.asarray(n[1], dtype=np.uint32), n[2], n[3], n[4]))
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))


def save_checkpoint(folder: Path, payload: Mapping[str, Any]) -> Path:
    folder = Path(folder)
    path = folder / CHECKPOINT
    with atomic_path(path) as tmp:
        torch.save({"format": FORMAT, **payload}, tmp)
    write_json(folder / "model.json", {"format": FORMAT, "spec": payload["spec"], "config": payload["config"],
                                       "step": payload["step"], "epoch": payload["epoch"]})
    return path


def save_best(folder: Path, payload: Mapping[str, Any]) -> Path:
    """Write best.pt (atomically) from a checkpoint payload, without the optimiser's state."""
    keep = ("config", "spec", "model", "step", "epoch", "encoding", "frame_size", "val")
    path = Path(folder) / BEST
    with atomic_path(path) as tmp:
        torch.save({"format": FORMAT, **{k: payload[k] for k in keep if k in payload}}, tmp)
    return path


def load_checkpoint(folder: Path, weights: str = "last") -> dict[str, Any] | None:
    """The checkpoint in `folder` (weights: last = checkpoint.pt, best = best.pt), or None when
    there is none."""
    if weights not in WEIGHTS:
        raise ValueError(f"unknown weights {weights!r}; one of {tuple(WEIGHTS)}")
    path = Path(folder) / WEIGHTS[weights]
    if not path.is_file():
        return None
    state = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise ValueError(f"{path} is not a textaff training checkpoint ({FORMAT})")
    return state


def write_metrics(folder: Path, history: Sequence[Mapping[str, Any]]) -> Path:
    path = Path(folder) / "metrics.jsonl"
    write_text(path, "".join(json.dumps(h, sort_keys=True) + "\n" for h in history))
    return path
