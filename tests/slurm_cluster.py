"""A real single-node Slurm cluster for the tests: scripts/slurm_cluster.sh installs slurm-wlm
and munge when missing (as scripts/install_chromium.sh does for the browser tests), writes a
slurm.conf for this host and starts munged, slurmctld and slurmd; `slurm_cluster` (a session
fixture) stops them at the end unless they were running before. A machine where the packages
cannot be installed skips the tests that use it, saying why."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path
from typing import Iterator

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "slurm_cluster.sh"
PARTITION = "test"


def _script(*args: str, timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", str(SCRIPT), *args], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="session")
def slurm_cluster() -> Iterator[str]:
    """SLURM_CONF of the running cluster (also exported to this process, so sbatch / squeue and
    every subprocess find it)."""
    was_running = _script("status").returncode == 0
    proc = _script("start")
    if proc.returncode == 3:
        pytest.skip(f"no Slurm cluster here: {proc.stderr.strip()}")
    assert proc.returncode == 0, f"slurm_cluster.sh start failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
    conf = proc.stdout.strip().splitlines()[-1].split("=", 1)[1]
    old = os.environ.get("SLURM_CONF")
    os.environ["SLURM_CONF"] = conf
    try:
        yield conf
    finally:
        if old is None:
            os.environ.pop("SLURM_CONF", None)
        else:
            os.environ["SLURM_CONF"] = old
        if not was_running:
            _script("stop", timeout=120)


def queue(job: str | None = None) -> str:
    """squeue's listing (array tasks one per line), for assertion messages."""
    cmd = ["squeue", "-h", "-r", "-o", "%i %T"] + (["-j", job] if job else [])
    return subprocess.run(cmd, capture_output=True, text=True).stdout
