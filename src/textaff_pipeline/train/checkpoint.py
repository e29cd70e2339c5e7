"""The checkpoint folder of a training run.

    CKPT/checkpoint.pt   model + optimiser + scaler state, step, epoch, batch within the epoch,
                         the epoch's running loss sums, the RNG states (torch, CUDA, numpy,
                         python), the training config and the model spec, the metrics history;
                         written atomically (a crash leaves the previous one)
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
from typing import Any, Mapping

import numpy as np
import torch

from ..io.atomic import atomic_path, write_json, write_text

__all__ = ["CHECKPOINT", "FORMAT", "load_checkpoint", "restore_rng", "rng_state", "save_checkpoint",
           "write_metrics"]

CHECKPOINT = "checkpoint.pt"
FORMAT = "textaff-train-checkpoint/1"


def rng_state() -> dict[str, Any]:
    np_state = np.random.get_state()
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


def load_checkpoint(folder: Path) -> dict[str, Any] | None:
    """The checkpoint in `folder`, or None when there is none."""
    path = Path(folder) / CHECKPOINT
    if not path.is_file():
        return None
    state = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise ValueError(f"{path} is not a textaff training checkpoint ({FORMAT})")
    return state


def write_metrics(folder: Path, history: list[Mapping[str, Any]]) -> Path:
    path = Path(folder) / "metrics.jsonl"
    write_text(path, "".join(json.dumps(h, sort_keys=True) + "\n" for h in history))
    return path
