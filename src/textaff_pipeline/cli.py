"""The `textaff` command line: flags -> config and calls; no pipeline logic lives here."""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any, Optional

import typer

from .commands.common import config_or_fail, fail, parse_sets, refuse_unreadable, setup_logging, source_clips_or_fail
from .commands.interrupt import stop_on_interrupt
from .commands.progress import echo_problems, progress_view, rerun_hint

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Build text-driven affordance tuples (contact heatmaps + trajectories) from egocentric video.")

log = logging.getLogger("textaff_pipeline.cli")

_fail, _parse_sets, _setup_logging = fail, parse_sets, setup_logging




def _executor(kind: Optional[str], config: Optional[Path], sets: list[str], retries: Optional[int],
              workers: Optional[int]) -> tuple[Any, Any]:
    """The executor a launch uses; its settings never enter the run's config (same rows)."""
    from .executors.base import ExecutorConfigError, create_executor, load_executor_config

    ov = _parse_sets(sets)
    for key, value in (("kind", kind), ("retries", retries), ("local.workers", workers)):
        if value is not None:
            ov[key] = value
    try:
        ecfg = load_executor_config(config, ov)
        return create_executor(ecfg), ecfg
    except (ExecutorConfigError, RuntimeError) as e:
        _fail(str(e))
        raise  # unreachable


def _run_units(ex: Any, ecfg: Any, run_dir: Path, units: list, on_clip: Any,
               pass_name: str = "all", on_status: Any = None) -> tuple[list, dict]:
    from .executors.base import run_with_retries

    return run_with_retries(ex, run_dir, units, on_clip=on_clip, retries=ecfg.retries, pass_name=pass_name,
                            on_status=on_status)


@app.command()
def build(
    root: Path = typer.Argument(..., help="Dataset root (layout depends on --source)."),
    source: str = typer.Option("local", "--source", "-s", help="Source layout: local | epic | ego4d."),
    out: Path = typer.Option(Path("runs/default"), "--out", "-o", help="Run folder to create or resume."),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="YAML preset, e.g. configs/default.yaml."),
    set_: list[str] = typer.Option([], "--set", help="Config override key=value (dotted), repeatable."),
    workers: Optional[int] = typer.Option(None, "--workers", "-w", help="Worker processes (local executor; default 1)."),
    executor: Optional[str] = typer.Option(None, "--executor", "-e", help="local | slurm | ray (default local)."),
    executor_config: Optional[Path] = typer.Option(None, "--executor-config", help="YAML with kind, retries and "
                                                   "local/slurm/ray sections (see README)."),
    exec_set: list[str] = typer.Option([], "--exec-set", help="Executor override key=value, e.g. "
                                       "slurm.partition=gpu; repeatable. Never part of the run's config."),
    retries: Optional[int] = typer.Option(None, "--retries", help="Extra rounds over units that did not finish."),
    debug: str = typer.Option("failed", "--debug", help="Per-clip debug folders: none | failed | all | sample:N "
                              "(failed clips always get theirs unless none)."),
    limit: Optional[int] = typer.Option(None, "--limit", help="Only the first N clips of the source."),
    shard_size: Optional[int] = typer.Option(None, "--shard-size", help="Clips per shard."),
    split: Optional[str] = typer.Option(None, "--split", help="epic: train | validation | all."),
    times: Optional[str] = typer.Option(None, "--times", help="ego4d: start-end | critical."),
    videos: Optional[str] = typer.Option(None, "--videos", help="ego4d: full_scale (v2/full_scale/<video_uid>.mp4) "
                                         "| clips (canonical clips, v2/clips/<clip_uid>.mp4, clip-relative times)."),
    pass_: str = typer.Option("all", "--pass", help="all (every stage) | cpu (the stages before the first "
                              "one that needs a GPU; saves their state) | gpu (the rest, from that state)."),
    extend: bool = typer.Option(False, "--extend", help="Add the clips the source lists now that the run lacks "
                                "(its clips are frozen at first launch) as new shards after the existing ones; "
                                "finished shards stay as they are. Same config and source only."),
    verbose: bool = typer.Option(False, "--verbose", "-v"),
) -> None:
    """Build (or resume) a run: only units without a done marker (for --pass cpu: without a cpu
    pass marker either) are run."""
    _setup_logging(verbose)
    from .build import BuildSpec, ExtendRefused, RunCreateError, RunMismatch, extend_run, new_source_clips, open_run
    from .config import ConfigError, load_config
    from .io.debug import DebugPolicy
    from .passes import PassError, check_pass_name, describe_pass, pending_for
    from .runner import write_debug_policy
    from .sources.base import SourceError
    from .state import run_status

    try:
        policy = DebugPolicy.parse(debug)
        check_pass_name(pass_)
    except (ValueError, PassError) as e:
        _fail(str(e))
    ex, ecfg = _executor(executor, executor_config, exec_set, retries, workers)
    overrides = _parse_sets(set_)
    if shard_size is not None:
        overrides["shard_size"] = shard_size
    try:
        cfg = load_config(config, overrides)
    except ConfigError as e:
        _fail(str(e))
    opts: dict[str, Any] = {}
    if split is not None:
        opts["split"] = split
    if times is not None:
        opts["times"] = times
    if videos is not None:
        opts["videos"] = videos
    spec = BuildSpec(source=source, root=str(root.resolve()), source_options=opts, limit=limit)
    try:
        layout, chash, created = open_run(out, cfg, spec)
    except (RunMismatch, RunCreateError, SourceError, KeyError, FileNotFoundError) as e:
        _fail(str(e).strip("'\""))
    if extend and not created:
        try:
            ext = extend_run(layout, cfg, spec)
        except (ExtendRefused, SourceError, KeyError) as e:
            _fail(str(e).strip("'\""))
        typer.echo(f"extended run {layout.root}: {ext.clips} new clip(s) in shard(s) "
                   f"{ext.shards[0]:05d}..{ext.shards[-1]:05d}" if ext.clips else
                   f"extend: the source lists no clip the run {layout.root} lacks")
    elif not created:
        try:
            new = new_source_clips(layout, spec)
        except (SourceError, KeyError) as e:  # resuming needs only the run folder
            log.warning("could not re-read the source to look for new clips: %s", e)
            new = []
        if new:
            typer.echo(f"note: the source now lists {len(new)} clip(s) this run does not have (its clips were "
                       "frozen at first launch); rerun this command with --extend to add them as new shards",
                       err=True)
    try:
        write_debug_policy(layout, policy)
    except OSError as e:
        _fail(f"{layout.root}: could not write {e.filename or 'the debug policy'} ({e.strerror or e})")
    pending = pending_for(layout, cfg, chash, pass_)
    st = run_status(layout, chash)
    refuse_unreadable(st, layout.root)
    todo = st.clips_total - st.clips_ok - st.clips_failed
    typer.echo(f"{'new' if created else 'resuming'} run {layout.root}: {st.clips_total} clips, "
               f"{len(pending)} unit(s) pending" + ("" if pass_ == "all" else f"; {describe_pass(cfg, pass_)}"))
    with stop_on_interrupt(layout, chash), progress_view(todo, verbose) as view:
        results, problems = _run_units(ex, ecfg, layout.root, pending, view.clip, pass_, on_status=view.status)
    st = run_status(layout, chash)
    wait_gpu = f"; {len(st.units_pending_gpu)} unit(s) wait for their gpu pass" if st.units_pending_gpu else ""
    typer.echo(f"done: {st.clips_ok} ok, {st.clips_failed} failed, {st.clips_pending} pending "
               f"({st.shards_done}/{st.shards_total} shards){wait_gpu}")
    echo_problems(problems, next_step=rerun_hint(layout.root, executor_config, ecfg.kind))
    if problems:
        raise typer.Exit(1)


@app.command()
def status(run: Path = typer.Argument(..., help="Run folder."),
           as_json: bool = typer.Option(False, "--json", help="Machine-readable output.")) -> None:
    """Shards done/pending/failed and clips ok/failed by stage, read from the run folder alone."""
    from .executors.base import heartbeat_state, pid_alive, read_progress
    from .io.integrity import RunFileError
    from .io.layout import RunLayout
    from .runner import load_run_config
    from .state import run_status

    layout = RunLayout(run)
    if not layout.config.is_file():
        _fail(f"{run} is not a run folder (no config.yaml)")
    _, chash = load_run_config(layout)
    try:
        st = run_status(layout, chash)
    except RunFileError as e:
        _fail(str(e))
    doc = {
        "run": str(run), "config_hash": chash,
        "shards": {"total": st.shards_total, "done": st.shards_done,
                   "pending": len([u for u in st.units_pending if ".r" not in u])},
        "pending_gpu": st.units_pending_gpu,
        "retry_units": {"done": len([u for u in st.units_done if ".r" in u]),
                        "pending": len([u for u in st.units_pending if ".r" in u])},
        "clips": {"total": st.clips_total, "ok": st.clips_ok, "failed": st.clips_failed,
                  "pending": st.clips_pending},
        "failed_by_stage": st.failed_by_stage, "failed_by_type": st.failed_by_type,
        "unreadable": st.unreadable,
        "running": [{"unit": p.unit, "executor": p.executor, "host": p.host, "pid": p.pid, "job_id": p.job_id,
                     "clips_done": p.clips_done, "seconds_since_update": round(time.time() - p.updated_at),
                     "alive": pid_alive(p), "state": heartbeat_state(p)} for p in read_progress(run)],
    }
    if as_json:
        typer.echo(json.dumps(doc, indent=2))
        if st.unreadable:
            raise typer.Exit(1)
        return
    typer.echo(f"run {run}  (config {chash})")
    typer.echo(f"shards: {doc['shards']['done']}/{doc['shards']['total']} done, "
               f"{doc['shards']['pending']} pending; retry passes: {doc['retry_units']['done']} done, "
               f"{doc['retry_units']['pending']} pending")
    if st.units_pending_gpu:
        typer.echo(f"pending-gpu: {len(st.units_pending_gpu)} unit(s) have their cpu pass done, "
                   "waiting for --pass gpu")
    typer.echo(f"clips:  {st.clips_ok} ok, {st.clips_failed} failed, {st.clips_pending} pending "
               f"of {st.clips_total}")
    for k, v in sorted(st.failed_by_stage.items()):
        typer.echo(f"  failed in {k}: {v}")
    for k, v in sorted(st.failed_by_type.items()):
        typer.echo(f"  error type {k}: {v}")
    for r in doc["running"]:
        job = f" ({r['executor']} job {r['job_id']})" if r["job_id"] else f" ({r['executor']})"
        gone = {"gone": " - worker gone, unit pending",
                "stale": " - stale heartbeat (its worker is gone or stuck), unit pending"}.get(r["state"], "")
        typer.echo(f"{'running' if r['state'] == 'running' else r['state']}: {r['unit']} on {r['host']}{job}: "
                   f"{r['clips_done']} clip(s), updated {r['seconds_since_update']} s ago{gone}")
    for line in st.unreadable:  # their clips count as pending above
        typer.echo(f"unreadable: {line}", err=True)
    if st.unreadable:
        raise typer.Exit(1)


@app.command("retry-failed")
def retry_failed(run: Path = typer.Argument(..., help="Run folder."),
                 workers: Optional[int] = typer.Option(None, "--workers", "-w"),
                 executor: Optional[str] = typer.Option(None, "--executor", "-e", help="local | slurm | ray"),
                 executor_config: Optional[Path] = typer.Option(None, "--executor-config"),
                 exec_set: list[str] = typer.Option([], "--exec-set"),
                 verbose: bool = typer.Option(False, "--verbose", "-v")) -> None:
    """Re-run only the clips that failed in their latest attempt, as a new pass (finished files
    are never edited)."""
    _setup_logging(verbose)
    from .io.integrity import RunFileError
    from .io.layout import RunLayout
    from .runner import load_run_config
    from .state import plan_retry, run_status

    ex, ecfg = _executor(executor, executor_config, exec_set, None, workers)
    layout = RunLayout(run)
    if not layout.config.is_file():
        _fail(f"{run} is not a run folder (no config.yaml)")
    _, chash = load_run_config(layout)
    try:
        units = plan_retry(layout, chash)
    except RunFileError as e:
        _fail(str(e))
    if not units:
        typer.echo("no failed clips to retry")
        return
    with stop_on_interrupt(layout, chash):
        results, problems = _run_units(ex, ecfg, layout.root, units, None)
    st = run_status(layout, chash)
    typer.echo(f"retried {sum(r.rows + r.errors for r in results)} clips in {len(results)} unit(s): "
               f"now {st.clips_ok} ok, {st.clips_failed} failed")
    for unit, why in sorted(problems.items()):
        typer.echo(f"unit {unit} did not finish: {why}", err=True)
    if problems:
        raise typer.Exit(1)


@app.command()
def classify(
    root: Path = typer.Argument(..., help="Dataset root."),
    source: str = typer.Option("local", "--source", "-s"),
    out: Path = typer.Option(..., "--out", "-o", help="Run folder whose cache a later build reuses."),
    config: Optional[Path] = typer.Option(None, "--config", "-c"),
    set_: list[str] = typer.Option([], "--set", help="Config override key=value, repeatable."),
    limit: Optional[int] = typer.Option(None, "--limit"),
    split: Optional[str] = typer.Option(None, "--split"),
    times: Optional[str] = typer.Option(None, "--times"),
    videos: Optional[str] = typer.Option(None, "--videos", help="ego4d: full_scale | clips."),
    verbose: bool = typer.Option(False, "--verbose", "-v"),
) -> None:
    """Run the interaction classification alone over a source: writes OUT/classify.parquet and the
    answer cache that `textaff build --out OUT` then reuses."""
    _setup_logging(verbose)
    from .stages.classify import classify_refs

    cfg = config_or_fail(config, set_)
    refs = source_clips_or_fail(source, root, split, times, limit, videos=videos)
    out.mkdir(parents=True, exist_ok=True)
    df = classify_refs(refs, cfg, out)
    ok = df["error_type"].isna()
    typer.echo(f"classified {int(ok.sum())}/{len(df)} clips: {int((df['interaction'] == 'hand').sum())} hand, "
               f"{int((df['interaction'] == 'tool').sum())} tool; table {out / 'classify.parquet'}")
    if not ok.all():
        typer.echo(f"{int((~ok).sum())} clips failed; rerun to retry them (answers are cached)", err=True)


@app.command()
def backends() -> None:
    """List the model backends (detector, segmenter, tracker, detection formats) and whether each
    can run on this machine, and if not, why."""
    from .backends.available import backend_report, format_report

    typer.echo(format_report(backend_report()))


def _register_command_modules() -> None:
    import importlib

    from .commands import COMMAND_MODULES

    for mod in COMMAND_MODULES:
        importlib.import_module(f"{__package__}.commands.{mod}").register(app)


_register_command_modules()


def main() -> None:  # pragma: no cover
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
