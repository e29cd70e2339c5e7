"""`textaff backends`: which model backends can run on this machine, and why not (the report is
backends/available.py's)."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    @app.command()
    def backends() -> None:
        """List the model backends (detector, segmenter, tracker, detection formats) and whether each
        can run on this machine, and if not, why."""
        from ..backends.available import backend_report, format_report

        typer.echo(format_report(backend_report()))
