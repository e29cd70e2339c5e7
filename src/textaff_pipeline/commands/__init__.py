"""The `textaff` commands, one module per command group: each defines `register(app)` adding
its typer commands (flags -> calls; no pipeline logic). cli.py registers every module listed
here, in this order (the order `textaff --help` lists the commands). What several commands
share: common.py (errors, overrides, logging), launcher.py (choosing the executor and running
units: build, launch, retry-failed), interrupt.py, progress.py."""

COMMAND_MODULES: tuple[str, ...] = ("build", "status", "retry", "classify", "backends", "evaluate", "debug",
                                    "cluster", "annotate", "train", "verify", "synth")
