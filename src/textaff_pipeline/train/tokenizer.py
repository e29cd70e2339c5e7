"""Text -> token ids for the models' text encoders.

`WordTokenizer` is for randomly initialised models (no vocabulary files to download): a
word-level vocabulary built from the training texts, saved inside the checkpoint.

    words:  lowercase, runs of [a-z0-9] (so "pick-up" is two words, "#C" is "c")
    ids:    0 <pad>, 1 <unk>, 2 <bos>, 3 <eos>, then the words by falling count, ties
            alphabetical (words seen fewer than `min_count` times map to <unk>)
    a text: <bos> w1 .. wn <eos>, truncated to `max_length` ids (the <eos> kept last), padded
            with <pad> to the longest text of the batch; attention mask 1 on real ids

The end id is 3, not 2: transformers' CLIP text model reads an end id of 2 as the old
convention and pools at the largest id instead of at the first <eos>.

`HFTokenizer` wraps a pretrained model's own tokenizer (loaded from a local folder, never
downloaded) and is saved beside the checkpoint with `save_pretrained`.
"""

from __future__ import annotations

import re
from collections import Counter
from pathlib import Path
from typing import Any, Iterable, Protocol

import torch

__all__ = ["HFTokenizer", "TextTokenizer", "WordTokenizer", "tokenizer_from_spec"]

PAD, UNK, BOS, EOS = 0, 1, 2, 3
SPECIALS = ("<pad>", "<unk>", "<bos>", "<eos>")


class TextTokenizer(Protocol):
    def __call__(self, texts: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """texts (B,) -> input_ids (B, L) int64, attention_mask (B, L) int64."""
        ...

    def spec(self) -> dict[str, Any]:
        """What rebuilds it (JSON-able; files it needs are written by save())."""
        ...

    def save(self, folder: Path) -> None:
        ...


def words_of(text: str) -> list[str]:
    return re.findall(r"[a-z0-9]+", str(text).lower())


class WordTokenizer:
    """Word-level vocabulary (module docstring)."""

    def __init__(self, vocab: Iterable[str], max_length: int = 16):
        self.vocab = list(vocab)
        if self.vocab[: len(SPECIALS)] != list(SPECIALS):
            raise ValueError(f"a vocabulary starts with the special tokens {SPECIALS}")
        if max_length < 2:
            raise ValueError("max_length must leave room for <bos> and <eos>")
        self.max_length = int(max_length)
        self.index = {w: i for i, w in enumerate(self.vocab)}

    @classmethod
    def build(cls, texts: Iterable[str], max_length: int = 16, min_count: int = 1,
              max_size: int | None = None) -> "WordTokenizer":
        counts = Counter(w for t in texts for w in words_of(t))
        words = sorted((w for w, c in counts.items() if c >= min_count), key=lambda w: (-counts[w], w))
        if max_size is not None:
            words = words[: max(0, int(max_size) - len(SPECIALS))]
        return cls(list(SPECIALS) + words, max_length)

    def __len__(self) -> int:
        return len(self.vocab)

    def ids(self, text: str) -> list[int]:
        body = [self.index.get(w, UNK) for w in words_of(text)][: self.max_length - 2]
        return [BOS, *body, EOS]

    def __call__(self, texts: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        rows = [self.ids(t) for t in texts]
        width = max((len(r) for r in rows), default=2)
        ids = torch.full((len(rows), width), PAD, dtype=torch.int64)  # (B, L)
        mask = torch.zeros((len(rows), width), dtype=torch.int64)  # (B, L)
        for i, r in enumerate(rows):
            ids[i, : len(r)] = torch.tensor(r, dtype=torch.int64)
            mask[i, : len(r)] = 1
        return ids, mask

    def spec(self) -> dict[str, Any]:
        return {"kind": "word", "vocab": list(self.vocab), "max_length": self.max_length}

    def save(self, folder: Path) -> None:  # everything is in spec()
        return None


class HFTokenizer:
    """A transformers tokenizer from a local folder or cached model name (local files only)."""

    def __init__(self, tokenizer: Any, max_length: int):
        self.tok = tokenizer
        self.max_length = int(max_length)

    @classmethod
    def load(cls, name_or_path: str | Path, max_length: int) -> "HFTokenizer":
        from transformers import AutoTokenizer

        return cls(AutoTokenizer.from_pretrained(str(name_or_path), local_files_only=True), max_length)

    def __call__(self, texts: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        enc = self.tok(list(texts), padding=True, truncation=True, max_length=self.max_length, return_tensors="pt")
        return enc["input_ids"].to(torch.int64), enc["attention_mask"].to(torch.int64)

    def spec(self) -> dict[str, Any]:
        return {"kind": "hf", "folder": "tokenizer", "max_length": self.max_length}

    def save(self, folder: Path) -> None:
        self.tok.save_pretrained(str(Path(folder) / "tokenizer"))


def tokenizer_from_spec(spec: dict[str, Any], folder: Path) -> TextTokenizer:
    """Rebuild a tokenizer saved with a checkpoint in `folder`."""
    if spec["kind"] == "word":
        return WordTokenizer(spec["vocab"], spec["max_length"])
    if spec["kind"] == "hf":
        return HFTokenizer.load(Path(folder) / spec["folder"], spec["max_length"])
    raise ValueError(f"unknown tokenizer kind {spec['kind']!r}")
