"""What `textaff backends` prints: every registered backend, whether it can run on this
machine with the given config, and why not."""

from __future__ import annotations

from typing import Any

from .registry import PROVIDERS, options_from_config, registry

# the modules that register backends, and the config section each kind reads its options from
KIND_SECTIONS = (("detector", "detect"), ("segmenter", "segment"), ("tracker", "track"),
                 ("detections_format", None))


def load_backends() -> None:
    """Import the backend modules (cheap: heavy libraries are imported only when a backend is
    built)."""
    for kind in PROVIDERS:
        registry(kind)


def backend_report(config: Any = None) -> list[dict[str, Any]]:
    """[{kind, name, available, why}] for every registered backend, checked with the options of
    `config` (a RunConfig; None = defaults). Kinds without a config section are checked with none."""
    load_backends()
    rows = []
    for kind, section_name in KIND_SECTIONS:
        reg = registry(kind)
        section = getattr(config, section_name, None) if (config is not None and section_name) else None
        for name in reg.names():
            opts = options_from_config(kind, name, section) if section is not None else {}
            why = reg.check(name, **opts)
            rows.append({"kind": kind, "name": name, "available": why is None, "why": why or ""})
    return rows


def format_report(rows: list[dict[str, Any]]) -> str:
    """A plain-text table of backend_report rows."""
    width = max([len(f"{r['kind']}/{r['name']}") for r in rows] + [8])
    lines = []
    for r in rows:
        tag = f"{r['kind']}/{r['name']}".ljust(width)
        lines.append(f"{tag}  {'yes' if r['available'] else 'no '}  {r['why']}".rstrip())
    return "\n".join(lines)
