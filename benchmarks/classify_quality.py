"""Interaction-classification quality on the labelled narration set.

    .venv/bin/python benchmarks/classify_quality.py                       # offline default (+ ablations)
    .venv/bin/python benchmarks/classify_quality.py --backend openai \\
        --base-url http://127.0.0.1:8000/v1 --model <served model>       # any OpenAI-compatible server

The set (`tests/data/narrations_labelled.csv`) holds real EPIC-KITCHENS-100 validation narrations
with their two preceding narrations, and Ego4D-style narrations written for it. Labels follow the
definitions in the prompt (hand: hands touch the object; tool: a held implement does) and were
written before the classifier; truth was read from the wider video sequence where it shows the
implement, so some rows cannot be inferred from the two narrations a classifier sees. The split
is by video (sha1(video_id) mod 10 < 4 -> dev): the offline rules were developed looking at dev
errors only; held-out is the number to quote.

Metrics: hand/tool accuracy over all rows; tool-name accuracy = rows labelled tool whose
prediction is tool with exactly the same canonical name; joint = both right on every row.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path

import pandas as pd

from textaff_pipeline.backends.llm import Classification, ClassifyRequest
from textaff_pipeline.backends.offline_classifier import OfflineClassifier
from textaff_pipeline.config import ClassifyConfig
from textaff_pipeline.stages.classify import build_classifier

DEFAULT_DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "narrations_labelled.csv"


def load_set(path: Path) -> pd.DataFrame:
    df = pd.read_csv(path, keep_default_na=False, dtype=str)
    df["ambiguous"] = df["ambiguous"].astype(int)
    return df


def requests_of(df: pd.DataFrame) -> list[ClassifyRequest]:
    return [ClassifyRequest(r.narration, tuple(c for c in (r.context_1, r.context_2) if c)) for r in df.itertuples()]


def score(df: pd.DataFrame, preds: list[Classification]) -> pd.DataFrame:
    out = df.copy()
    out["pred_interaction"] = [p.interaction if p.ok else "error" for p in preds]
    out["pred_tool"] = [p.tool or "" for p in preds]
    out["pred_source"] = [p.source for p in preds]
    out["ok_interaction"] = out.pred_interaction == out.interaction
    out["ok_tool"] = (out.interaction == "tool") & out.ok_interaction & (out.pred_tool == out.tool)
    out["ok_joint"] = out.ok_interaction & ((out.interaction == "hand") | out.ok_tool)
    return out


def _row(name: str, s: pd.DataFrame) -> str:
    nt = int((s.interaction == "tool").sum())
    acc_i = s.ok_interaction.mean()
    acc_t = s.ok_tool.sum() / nt if nt else float("nan")
    return (f"  {name:<22} n={len(s):>3}  hand/tool {acc_i:6.1%}  tool-name {acc_t:6.1%} (of {nt:>3})"
            f"  joint {s.ok_joint.mean():6.1%}")


def report(title: str, s: pd.DataFrame, seconds: float, show_errors: int) -> None:
    print(f"\n== {title}  ({seconds:.2f} s, {len(s) / max(seconds, 1e-9):.0f} narrations/s)")
    print(_row("all", s))
    for split in ("dev", "heldout"):
        print(_row(split, s[s.split == split]))
    for style in ("epic", "ego4d"):
        print(_row(f"{style}", s[s["style"] == style]))
        for split in ("dev", "heldout"):
            print(_row(f"{style} {split}", s[(s["style"] == style) & (s.split == split)]))
    print(_row("unambiguous rows", s[s.ambiguous == 0]))
    print(_row("ambiguous rows", s[s.ambiguous == 1]))
    conf = pd.crosstab(s.interaction, s.pred_interaction, rownames=["truth"], colnames=["predicted"])
    print("  confusion (rows truth, columns predicted):")
    print("    " + conf.to_string().replace("\n", "\n    "))
    wrong_tools = Counter((r.tool, r.pred_tool or "-") for r in s.itertuples()
                          if r.interaction == "tool" and r.pred_interaction == "tool" and not r.ok_tool)
    if wrong_tools:
        print("  wrong tool names (truth -> predicted): "
              + ", ".join(f"{a}->{b} x{n}" for (a, b), n in wrong_tools.most_common(10)))
    print("  decided by: " + ", ".join(f"{k} {v}" for k, v in Counter(s.pred_source).most_common()))
    if show_errors:
        bad = s[~s.ok_joint]
        print(f"  errors ({len(bad)}; first {min(show_errors, len(bad))}):")
        for r in bad.head(show_errors).itertuples():
            print(f"    [{r.split}] {r.context_1!r} | {r.context_2!r} >> {r.narration!r}: truth {r.interaction}/"
                  f"{r.tool or '-'}, predicted {r.pred_interaction}/{r.pred_tool or '-'} ({r.pred_source})")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--backend", choices=("offline", "openai"), default="offline")
    ap.add_argument("--base-url")
    ap.add_argument("--model")
    ap.add_argument("--concurrency", type=int, default=8)
    ap.add_argument("--no-ablations", action="store_true", help="offline: only the default configuration")
    ap.add_argument("--errors", type=int, default=0, help="list this many wrong rows per configuration")
    args = ap.parse_args(argv)

    df = load_set(args.data)
    print(f"labelled set: {args.data} ({len(df)} narrations: "
          + ", ".join(f"{k} {v}" for k, v in df.groupby(["style", "split"]).size().items()) + ")")
    reqs = requests_of(df)
    runs: list[tuple[str, object]] = []
    if args.backend == "offline":
        runs.append(("offline default (lexicon + rules + embedding fallback)", OfflineClassifier(use_embedding=True)))
        if not args.no_ablations:
            runs.append(("ablation: lexicon + rules, no embedding", OfflineClassifier(use_embedding=False)))
            runs.append(("ablation: no verb rules (explicit 'with'/context + embedding prototypes)",
                         OfflineClassifier(use_embedding=True, verb_rules=False)))
    else:
        cfg = replace(ClassifyConfig(), backend="openai", base_url=args.base_url, model=args.model,
                      concurrency=args.concurrency)
        runs.append((f"LLM {args.model} at {args.base_url}", build_classifier(cfg, None)))
    for title, backend in runs:
        t0 = time.perf_counter()
        preds = backend.classify_many(reqs)  # type: ignore[attr-defined]
        dt = time.perf_counter() - t0
        report(title, score(df, preds), dt, args.errors)
    return 0


if __name__ == "__main__":
    sys.exit(main())
