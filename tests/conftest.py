"""Fixtures shared by more than one test file (pytest finds them here); helpers that are not
fixtures live in helpers.py, contract.py, real_data.py, slurm_cluster.py."""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Iterator

import pytest

from contract import N_CLIPS, SAMPLES, open_contract_run, signature
from slurm_cluster import run_script
from textaff_pipeline.executors.base import ExecutorConfig, create_executor
from textaff_pipeline.state import pending_units


@pytest.fixture(scope="session")
def slurm_cluster() -> Iterator[str]:
    """SLURM_CONF of the running cluster (also exported to this process, so sbatch / squeue and
    every subprocess find it)."""
    was_running = run_script("status").returncode == 0
    proc = run_script("start")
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
            run_script("stop", timeout=120)


@pytest.fixture(scope="module")
def contract_data(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("data") / "local"
    shutil.copytree(SAMPLES, root)
    return root


@pytest.fixture(scope="module")
def contract_rows(tmp_path_factory, contract_data) -> list[tuple]:
    run = tmp_path_factory.mktemp("baseline")
    layout, chash = open_contract_run(run, contract_data)
    results, problems = create_executor(ExecutorConfig(kind="local")).run(layout.root, pending_units(layout, chash))
    assert not problems and len(results) == N_CLIPS
    sig = signature(run)
    assert len(sig) == N_CLIPS
    return sig
