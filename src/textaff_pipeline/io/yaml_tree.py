"""The one loader of settings files: a YAML file plus dotted overrides (`--set a.b=1`,
`--exec-set slurm.partition=gpu`) into a tree of frozen dataclasses, every problem one line that
names the key, or the file with its line and column.

Two trees use it: the run's config (`config.load_config`, which also checks every value) and the
executor settings (`executors/base.load_executor_config`, never part of the run's config). Each
passes a `Words`: its error class and how its messages name a key and a file."""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Optional

import yaml

# (dotted key, the field's type hint, the value) -> raise words.error when the value is unusable
CheckValue = Callable[[str, Any, Any], None]


@dataclass(frozen=True)
class Words:
    """How one settings tree names things in its one-line errors."""

    error: type[Exception]  # raised for every problem
    key: str  # "config key": "unknown config key 'x'", "config key x must be a mapping"
    file: str  # "config file": "config file not found: PATH"
    example: str  # a dotted key of the tree, for "... is not a dotted name like frames.fps"


def read_yaml(path: Path, words: Words) -> Any:
    """The parsed file; malformed YAML is `PATH, line L, column C: not valid YAML (why)`."""
    try:
        return yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f", line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        what = getattr(e, "problem", None) or str(e).splitlines()[0]
        raise words.error(f"{path}{where}: not valid YAML ({what})") from None
    except (OSError, UnicodeDecodeError) as e:
        raise words.error(f"{path}: cannot read it ({e})") from None


def read_mapping(path: str | Path, words: Words, section: Optional[str] = None) -> dict[str, Any]:
    """A YAML file whose top level is a mapping (empty: {}); with `section`, the mapping under
    that top-level key when the file has one (`executor:` ...), else the top level itself."""
    p = Path(path)
    if not p.is_file():
        raise words.error(f"{words.file} not found: {p}")
    loaded = read_yaml(p, words) or {}
    if not isinstance(loaded, dict):
        raise words.error(f"{p}: top level must be a mapping")
    if section is not None and section in loaded:
        loaded = loaded[section] or {}
        if not isinstance(loaded, dict):
            raise words.error(f"{p}: {section} must be a mapping")
    return loaded


def set_dotted(tree: dict[str, Any], dotted: str, value: Any, words: Words) -> None:
    """tree["a"]["b"] = value for "a.b" (missing mappings are made)."""
    parts = dotted.split(".")
    if not all(parts):
        raise words.error(f"{words.key} {dotted!r} is not a dotted name like {words.example}")
    node = tree
    for i, p in enumerate(parts[:-1]):
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise words.error(f"{words.key} {'.'.join(parts[:i + 1])} must be a mapping, got {node!r}")
    node[parts[-1]] = value


def build_tree(cls: type, data: Mapping[str, Any], words: Words, check: Optional[CheckValue] = None,
               where: str = "") -> Any:
    """`cls(**data)` with nested dataclass fields built from nested mappings; an unknown key is an
    error listing the known ones; a list given for a tuple field becomes a tuple; `check` sees
    every leaf value with its dotted key and type hint."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls) if check is not None else {}
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        if key not in fields:
            raise words.error(f"unknown {words.key} '{where}{key}'; known: {sorted(fields)}")
        f = fields[key]
        sub = f.default_factory if f.default_factory is not dataclasses.MISSING else None
        if sub is not None and dataclasses.is_dataclass(sub):
            if not isinstance(value, dict):
                raise words.error(f"{words.key} {where}{key} must be a mapping, got {value!r}")
            kwargs[key] = build_tree(sub, value, words, check, f"{where}{key}.")
            continue
        if check is not None:
            check(f"{where}{key}", hints[key], value)
        kwargs[key] = tuple(value) if isinstance(f.default, tuple) and isinstance(value, list) else value
    return cls(**kwargs)


def load_tree(cls: type, path: str | Path | None, overrides: Optional[Mapping[str, Any]], words: Words,
              check: Optional[CheckValue] = None, section: Optional[str] = None) -> Any:
    """The tree of a YAML file (or of the defaults, without one) with dotted overrides applied
    on top, e.g. {"homography.feature": "orb"}."""
    data: dict[str, Any] = {} if path is None else read_mapping(path, words, section)
    for dotted, value in (overrides or {}).items():
        set_dotted(data, dotted, value, words)
    return build_tree(cls, data, words, check)
