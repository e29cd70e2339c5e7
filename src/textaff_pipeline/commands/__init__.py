"""CLI command groups that live beside cli.py: each module defines `register(app)` adding its
typer commands (flags -> calls; no pipeline logic). cli.py registers every module listed here."""

COMMAND_MODULES: tuple[str, ...] = ("evaluate", "debug", "cluster", "annotate", "train", "verify", "synth")
