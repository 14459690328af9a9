"""The Dask driver of a campaign: every run of a spec on a ``dask.distributed`` cluster, results kept.

:func:`run_campaign` plans the runs of a :class:`~qprate.campaigns.spec.CampaignSpec`, skips
those already recorded in ``out/results.parquet`` (:class:`~qprate.campaigns.store.ResultStore`),
and submits the others, one Dask task per run (:func:`qprate.campaigns.run.execute` of the run
function), to

* a local cluster (default, :func:`local_cluster`): ``dask.distributed.LocalCluster`` with one
  process per worker and one worker per core (``processes=True``, ``threads_per_worker=1``,
  ``workers`` of them, default ``os.cpu_count()``), every server bound to 127.0.0.1 (the
  scheduler's HTTP endpoints on a free port, no dashboard); or
* any running Dask scheduler (``scheduler="tcp://host:port"``), whose workers must have the
  same qprate installed (and, for a task given by path, the file at the same path).

Results are collected as they finish (``distributed.as_completed``) and written in batches of
``spec.batch`` rows, at least every :data:`FLUSH_SECONDS` and at the end, also when the
campaign is interrupted (Ctrl-C), so a finished run is never lost and a restart with the same
``out`` finishes the rest. A run that raises is recorded with its error (the run function
catches it on the worker). A run whose worker process dies (``KilledWorker``: the local
scheduler gives up on a task at the first death of its worker, :data:`LOCAL_CONFIG`, so the
driver sees and counts every such retry; an external scheduler first reschedules it itself up
to its own ``distributed.scheduler.allowed-failures``) is submitted again, under a new key,
up to ``spec.retries`` times, then recorded as an error. Every run is recorded
exactly once. A tqdm progress bar counts the finished runs and shows how many succeeded,
failed, raised and were retried. Finally the report is written (:mod:`qprate.campaigns.report`).

Alongside the results, ``out/spec.toml`` keeps the spec's text and ``out/campaign.json``
(:mod:`qprate.campaigns.meta`) the planned runs and every session (start, wall time,
scheduler, workers, counts).
The format of the spec and of the results: ``docs/campaigns.md``.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from ..errors import InvalidParameterError, OutputPathError
from ..sim.log import check_output_folder, output_file
from .meta import append_session, write_meta
from .run import RunFunction, error_row, execute, run_beam
from .spec import CampaignSpec, RunParams, load_spec
from .store import RESULTS_NAME, ResultStore, schema_columns

#: Longest time finished rows wait in memory before they are written [s].
FLUSH_SECONDS = 30.0
#: The copy of the spec's text in the output folder.
SPEC_COPY = "spec.toml"


@dataclass(frozen=True)
class CampaignResult:
    """What :func:`run_campaign` did.

    Attributes:
        out: the output folder.
        runs: runs of the spec.
        skipped: runs already recorded before this call.
        finished: runs recorded by this call (``ok + failed + errors``).
        ok / failed / errors: of which succeeded, failed a phase, raised (or lost their worker
            more than ``retries`` times).
        retried: resubmissions after a worker died.
        wall_time: wall time of this call [s].
        scheduler: ``"local"`` or the scheduler's address.
        workers: workers the cluster had at the start (0 when nothing was submitted).
        results: the results dataset folder.
        report: ``out/REPORT.md``, or None when no report was written.
    """

    out: Path
    runs: int
    skipped: int
    finished: int
    ok: int
    failed: int
    errors: int
    retried: int
    wall_time: float
    scheduler: str
    workers: int
    results: Path
    report: Path | None


def _status_counts(rows: list[dict[str, Any]]) -> tuple[int, int, int]:
    ok = sum(1 for r in rows if r.get("status") == "ok")
    err = sum(1 for r in rows if r.get("status") == "error")
    return ok, len(rows) - ok - err, err


def _check_args(workers: int | None, scheduler: str | None) -> None:
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= 1024):
        raise InvalidParameterError(f"workers must be an integer in [1, 1024]; got {workers!r}")
    if scheduler is not None:
        if workers is not None:
            raise InvalidParameterError("workers and scheduler exclude each other: an external scheduler has its own "
                                        "workers (start them with 'dask worker')")
        if not isinstance(scheduler, str) or "://" not in scheduler:
            raise InvalidParameterError(f"scheduler must be an address like 'tcp://127.0.0.1:8786'; got {scheduler!r}")


#: Scheduler settings of the local cluster: a task errs (``KilledWorker``) at the first death of its
#: worker, so the driver resubmits and counts it, and a worker holds only the run it executes
#: (no queued run dies with it).
LOCAL_CONFIG = {"distributed.scheduler.allowed-failures": 0, "distributed.scheduler.worker-saturation": 1.0}


def local_cluster(workers: int | None = None) -> Any:
    """The local ``LocalCluster`` of a campaign (module doc): ``workers`` processes of one thread, on 127.0.0.1."""
    import dask
    from distributed import LocalCluster

    with dask.config.set(LOCAL_CONFIG):
        return LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                            host="127.0.0.1", dashboard_address="127.0.0.1:0", scheduler_kwargs={"dashboard": False},
                            silence_logs=logging.ERROR)


def _client(workers: int | None, scheduler: str | None) -> tuple[Any, Any]:
    """The Dask client and the local cluster it owns (None for an external scheduler)."""
    from distributed import Client

    if scheduler is not None:
        return Client(scheduler, timeout="20s"), None
    cluster = local_cluster(workers)
    return Client(cluster), cluster


def _worker_lost(exc: BaseException) -> bool:
    """Whether a task's exception means that it never ran to its end (its worker died, or it was cancelled)."""
    import concurrent.futures

    from distributed import KilledWorker
    from distributed.comm.core import CommClosedError

    return isinstance(exc, (KilledWorker, CommClosedError, concurrent.futures.CancelledError))


def _exception(fut: Any) -> BaseException:
    """The exception of a future that did not finish (a cancelled one raises it when asked)."""
    try:
        exc = fut.exception()
    except BaseException as err:  # CancelledError of a future the scheduler lost or cancelled
        return err
    return exc if exc is not None else RuntimeError(f"task {fut.key} ended with status {fut.status!r}")


def _key(p: RunParams, attempt: int) -> str:
    return f"qprate-run-{p.run_id}-{attempt}"


def run_campaign(spec: CampaignSpec | str | Path, out: str | Path, workers: int | None = None,
                 scheduler: str | None = None, *, run_fn: RunFunction | None = None, progress: bool = True,
                 report: bool = True, on_row: Callable[[dict[str, Any]], None] | None = None,
                 force: bool = False) -> CampaignResult:
    """Run a campaign on Dask (module doc).

    Args:
        spec: a :class:`CampaignSpec` or its file.
        out: the output folder (created if missing): results, spec copy, report, plots.
        workers: local worker processes (default one per core); not with ``scheduler``.
        scheduler: address of a running Dask scheduler, e.g. ``"tcp://127.0.0.1:8786"``.
        run_fn: the run function (default :func:`~qprate.campaigns.run.run_beam`); any
            picklable ``fn(RunParams) -> dict`` of the columns of :mod:`qprate.campaigns.columns`.
        progress: show the progress bar (standard error).
        report: write ``REPORT.md`` and the plots at the end.
        on_row: called on the driver with every recorded row, in order of completion.
        force: when ``out`` holds the results of another spec (its ``spec.toml`` differs),
            delete them and start afresh; without it that is refused.

    Raises:
        ScenarioError: an invalid spec file (named with the field).
        InvalidParameterError: bad ``workers`` / ``scheduler``.
        OutputPathError: ``out`` is not a writable folder, or (without ``force``) holds the
            results of another spec (checked before anything runs).
    """
    wall = time.perf_counter()
    started = datetime.now(timezone.utc).isoformat(timespec="seconds")
    spec = load_spec(spec) if not isinstance(spec, CampaignSpec) else spec
    _check_args(workers, scheduler)
    out = check_output_folder(Path(out))
    out.mkdir(parents=True, exist_ok=True)
    _claim(out, spec, force)
    if spec.text:
        output_file(out, SPEC_COPY).write_text(spec.text, encoding="utf-8")
    store = ResultStore(out / RESULTS_NAME, schema_columns([g.name for g in spec.gains], [n for n, _ in spec.phases]))
    store.clean()
    done = store.recorded_ids()
    planned = spec.runs()
    write_meta(out, spec, [p.run_id for p in planned])
    todo = [p for p in planned if p.run_id not in done]
    rows: list[dict[str, Any]] = []
    retried, n_workers, interrupted = 0, 0, False
    where = scheduler or "local"
    try:
        if todo:
            rows, retried, n_workers = _submit(spec, todo, store, workers, scheduler, run_fn or run_beam, progress,
                                               on_row)
    except KeyboardInterrupt:
        interrupted = True
        raise
    finally:
        ok, failed, errors = _status_counts(rows)
        append_session(out, {"started": started, "wall_time": round(time.perf_counter() - wall, 3),
                                    "scheduler": where, "workers": n_workers, "planned": len(planned),
                                    "skipped": len(planned) - len(todo), "recorded": len(rows), "ok": ok,
                                    "failed": failed, "errors": errors, "retried": retried,
                                    "interrupted": interrupted,
                                    "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None})
    report_path = None
    if report:
        from .report import write_report

        report_path = write_report(out)
    return CampaignResult(out, len(planned), len(planned) - len(todo), len(rows), ok, failed, errors, retried,
                          time.perf_counter() - wall, where, n_workers, store.folder, report_path)


def _claim(out: Path, spec: CampaignSpec, force: bool) -> None:
    """Refuse (or, with ``force``, clear) an output folder that holds another spec's campaign.

    The same spec (same ``spec.toml`` text) resumes: its recorded runs are skipped and the
    report is written again from all of them (it is derived from the results, never edited).
    """
    previous = out / SPEC_COPY
    store = out / RESULTS_NAME
    if not previous.is_file() and not store.exists():
        return
    if previous.is_file() and spec.text and previous.read_text(encoding="utf-8") == spec.text:
        return
    if not force:
        raise OutputPathError(
            f"output folder {str(out)!r} holds the results of another campaign ({str(previous)!r} differs from "
            f"the spec given); use a new --out to keep them, --force to replace them, or the same spec to resume")
    import shutil

    shutil.rmtree(store, ignore_errors=True)
    for name in (SPEC_COPY, "campaign.json", "REPORT.md"):
        (out / name).unlink(missing_ok=True)
    for png in out.glob("*.png"):
        png.unlink()


def _submit(spec: CampaignSpec, todo: list[RunParams], store: ResultStore, workers: int | None,
            scheduler: str | None, fn: RunFunction, progress: bool,
            on_row: Callable[[dict[str, Any]], None] | None) -> tuple[list[dict[str, Any]], int, int]:
    """Submit ``todo``, collect and write the rows; returns (rows, resubmissions, workers at the start)."""
    from distributed import as_completed
    from tqdm import tqdm

    client, cluster = _client(workers, scheduler)
    rows: list[dict[str, Any]] = []
    pending: list[dict[str, Any]] = []
    retried = 0
    last_flush = time.monotonic()
    bar = tqdm(total=len(todo), desc=f"campaign {spec.name}", unit="run", disable=not progress, smoothing=0.0)
    try:
        n_workers = len(client.scheduler_info().get("workers", {}))
        meta: dict[str, tuple[RunParams, int]] = {}
        futures = []
        for p in todo:
            fut = client.submit(execute, fn, p, key=_key(p, 0), pure=False)
            meta[fut.key] = (p, 0)
            futures.append(fut)
        done = as_completed(futures)
        for fut in done:
            p, attempt = meta.pop(fut.key)
            if fut.status == "finished":
                row = fut.result()
            else:
                exc = _exception(fut)
                if _worker_lost(exc) and attempt < spec.retries:
                    again = client.submit(execute, fn, p, key=_key(p, attempt + 1), pure=False)
                    meta[again.key] = (p, attempt + 1)
                    done.add(again)
                    retried += 1
                    fut.release()
                    bar.set_postfix(_postfix(rows, retried), refresh=True)
                    continue
                row = error_row(p, exc, attempt + 1)
            fut.release()
            rows.append(row)
            pending.append(row)
            if on_row is not None:
                on_row(row)
            if len(pending) >= spec.batch or time.monotonic() - last_flush > FLUSH_SECONDS:
                store.write(pending)
                pending, last_flush = [], time.monotonic()
            bar.set_postfix(_postfix(rows, retried), refresh=False)
            bar.update(1)
    finally:
        store.write(pending)
        bar.close()
        client.close()
        if cluster is not None:
            cluster.close()
    return rows, retried, n_workers


def _postfix(rows: list[dict[str, Any]], retried: int) -> dict[str, int]:
    ok, failed, errors = _status_counts(rows)
    return {"ok": ok, "failed": failed, "errors": errors, "retried": retried}


__all__ = ["FLUSH_SECONDS", "LOCAL_CONFIG", "SPEC_COPY", "CampaignResult", "local_cluster", "run_campaign"]
