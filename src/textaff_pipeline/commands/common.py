"""What every command shares: the one-line error exit, `key=value` overrides, console logging."""

from __future__ import annotations

import logging
from typing import Any, NoReturn

import typer
import yaml


def fail(msg: str, code: int = 2) -> NoReturn:
    """Print `error: msg` on stderr and exit with `code` (2: bad input, nothing was done)."""
    typer.echo(f"error: {msg}", err=True)
    raise typer.Exit(code)


def parse_sets(sets: list[str], flag: str = "--set") -> dict[str, Any]:
    """["a.b=1", "c=x"] -> {"a.b": 1, "c": "x"} (values parsed as YAML scalars)."""
    out: dict[str, Any] = {}
    for s in sets:
        if "=" not in s:
            fail(f"{flag} expects key=value, got {s!r}")
        k, v = s.split("=", 1)
        out[k.strip()] = yaml.safe_load(v)
    return out


def setup_logging(verbose: bool) -> None:
    """Console shows warnings (info with -v); the per-unit log files in a run folder get info
    regardless, since the level is set on the console handler, not on the loggers."""
    handler = logging.StreamHandler()
    handler.setLevel(logging.INFO if verbose else logging.WARNING)
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.addHandler(handler)
    root.setLevel(logging.INFO)
