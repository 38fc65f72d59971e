"""``tandem-gcs campaign FILE.toml``: a scenario matrix flown case by case, each case in a fresh
local stack on private ports, N stacks at once here (``--jobs``) or spread over a Dask cluster
(``--scheduler tcp://HOST:8786``), into one results table, a report and figures.

The file format and its validation: :mod:`ground.campaign.spec`; one case on a worker:
:mod:`ground.campaign.run`; the table: :mod:`ground.campaign.results`; the report:
:mod:`ground.campaign.report`. Re-running the same campaign into the same ``--out`` resumes:
cases with a row are skipped (rows whose case could not fly, ``result = "error"``, are flown
again). ``--rerun CASE_ID`` re-flies one row of ``--out``'s table from the row alone.

Exit codes: 0 every case flew (whatever its result), 1 some case could not fly (an "error"
row), 2 a bad campaign file or arguments, 130 interrupted (finished rows are kept).
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import sys
import tempfile
import threading
import time
import uuid
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures import as_completed as local_as_completed
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

from common.config import default_config_dir
from ground.campaign.cli import DEFAULT_OUT_ROOT, add_arguments, usable_cores
from ground.campaign.config import case_config_texts, config_texts
from ground.campaign.report import success, write_report
from ground.campaign.results import ResultsTable
from ground.campaign.run import CaseTask, fly_args, rerun_task, retire_warm_stack, run_case
from ground.campaign.spec import Campaign, CampaignError, load_campaign

EXIT_OK, EXIT_CASE_ERRORS, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
RETIRE_TIMEOUT_S = 60.0  # for every local worker to stop its warm stack at the end
DETERMINISTIC_COLUMNS = (  # what a lockstep re-flight must reproduce exactly
    "result",
    "reason",
    "rmse_m",
    "rmse_clipped_m",
    "rmse_clipped_last10_m",
    "max_violation_x_m",
    "max_violation_alpha_deg",
    "max_violation_beta_deg",
    "rotor_min_rad_s",
    "rotor_max_rad_s",
    "ticks",
    "sim_s",
)


def run_campaign(args) -> int:
    """The ``campaign`` subcommand."""
    if args.rerun:
        return _rerun(args)
    if not args.file:
        return _usage("a campaign FILE is required (or --rerun CASE_ID --out DIR)")
    if args.jobs is not None and args.jobs < 1:
        return _usage(f"--jobs must be >= 1, got {args.jobs}")
    if args.store and not args.scheduler:
        return _usage("--store needs --scheduler (locally everything goes to --out)")
    config_dir = Path(args.config) if args.config else default_config_dir()
    try:
        campaign = load_campaign(args.file, config_dir)
    except CampaignError as exc:
        return _usage(str(exc))
    out = Path(args.out or Path(DEFAULT_OUT_ROOT) / campaign.name)
    results = ResultsTable(out)
    if args.dry_run:
        print_cases(campaign, results)
        return EXIT_OK
    try:  # before anything flies: a campaign must be able to keep its rows
        out.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=out).close()
    except OSError as exc:
        return _usage(f"--out {out}: cannot write there ({exc.strerror or exc})")
    base_texts = config_texts(config_dir)
    todo = [c for c in campaign.cases if not results.finished(c.case_id)]
    skipped = len(campaign.cases) - len(todo)
    store = Path(args.store) if args.store else None
    warm = getattr(args, "stack", "warm") == "warm"
    tasks = [
        _task(campaign, case, base_texts, out, store, bool(args.scheduler), warm) for case in todo
    ]
    where = args.scheduler or f"{args.jobs or usable_cores()} local job(s)"
    _eprint(
        f"campaign {campaign.name}: {len(campaign.cases)} cases, {skipped} already in {out}, "
        f"{len(tasks)} to fly on {where}"
    )
    progress = Progress(len(tasks), min(args.jobs or usable_cores(), max(len(tasks), 1)))
    try:
        if not tasks:
            pass
        elif args.scheduler:
            _run_dask(tasks, args.scheduler, results, out, progress)
        else:
            _run_local(tasks, args.jobs or usable_cores(), results, progress)
    except KeyboardInterrupt:
        progress.close()
        _eprint(f"interrupted: {len(results.rows)} rows kept in {out}")
        return EXIT_INTERRUPTED
    progress.close()
    ids = {c.case_id for c in campaign.cases}
    rows = [r for r in results.ordered() if r["case_id"] in ids]
    others = len(results.rows) - len(rows)
    if others:
        _eprint(f"note: {out} also holds {others} rows of cases not in this campaign file")
    results.save()
    throughput = progress.summary() if tasks else None
    if throughput:
        _eprint(f"throughput: {throughput}")
    if not args.no_report:
        report = write_report(rows, campaign.axis_names, campaign.name, out, throughput)
        _eprint(f"report: {report}")
    errors = sum(r.get("result") == "error" for r in rows)
    _eprint(
        f"campaign {campaign.name}: {sum(success(r) for r in rows)}/{len(rows)} succeeded, "
        f"{errors} could not fly; results: {out / 'results.parquet'}"
    )
    return EXIT_CASE_ERRORS if errors else EXIT_OK


def _task(
    campaign: Campaign, case, base_texts, out: Path, store: Path | None, remote: bool, warm: bool
):
    if remote and store is None:  # the worker's own temporary dirs; the recording comes back
        work, recordings, ship = "", "", True
    else:
        root = (store or out).resolve()
        work, recordings, ship = str(root / "cases"), str(root / "recordings"), False
    return CaseTask(
        case_id=case.case_id,
        index=case.index,
        campaign=campaign.name,
        axes=case.axes,
        spec=case.spec,
        config_texts=case_config_texts(base_texts, case.spec),
        work_dir=work,
        recordings_dir=recordings,
        start_timeout_s=campaign.start_timeout_s,
        wall_timeout_s=campaign.wall_timeout_s,
        ship_recording=ship,
        warm=warm,
    )


def _run_local(tasks: list[CaseTask], jobs: int, results: ResultsTable, progress) -> None:
    """N worker processes (spawned: each case's ground session in a clean interpreter); at
    the end each retires its warm stack (a process cannot exit while its bus session runs)."""
    ctx = multiprocessing.get_context("spawn")
    workers = min(jobs, len(tasks))
    barrier = ctx.Barrier(workers)
    with ProcessPoolExecutor(
        max_workers=workers, mp_context=ctx, initializer=_keep_barrier, initargs=(barrier,)
    ) as pool:
        futures = {pool.submit(run_case, t): t for t in tasks}
        try:
            for fut in local_as_completed(futures):
                _record(futures[fut], fut, results, None, progress)
        except KeyboardInterrupt:
            for fut in futures:
                fut.cancel()
            raise
        finally:
            with contextlib.suppress(BrokenProcessPool):  # a dead worker took its stack along
                for retired in [pool.submit(_retire_at_barrier) for _ in range(workers)]:
                    retired.exception()


_barrier: list = []  # a local worker's end-of-campaign barrier (one per pool)


def _keep_barrier(barrier) -> None:
    _barrier.append(barrier)


def _retire_at_barrier() -> None:
    """Stop this worker's warm stack, then wait for the other workers to take theirs: every
    worker gets exactly one of these tasks."""
    retire_warm_stack()
    with contextlib.suppress(threading.BrokenBarrierError):
        _barrier[0].wait(timeout=RETIRE_TIMEOUT_S)


def _run_dask(tasks, address: str, results: ResultsTable, out: Path, progress) -> None:
    """The same tasks on a Dask cluster: one task per case, as_completed brings rows back."""
    from distributed import Client, as_completed

    token = uuid.uuid4().hex[:8]
    with Client(address, timeout="30s") as client:
        progress.workers = max(1, len(client.scheduler_info()["workers"]))
        futures = {
            client.submit(run_case, t, key=f"tandem-case-{t.case_id}-{token}", pure=False): t
            for t in tasks
        }
        try:
            for fut in as_completed(list(futures)):
                _record(futures[fut], fut, results, out, progress)
        except KeyboardInterrupt:
            client.cancel(list(futures))
            raise
        finally:  # the workers outlive the campaign: their warm stacks do not
            client.run(retire_warm_stack)


def _record(task: CaseTask, fut, results: ResultsTable, out: Path | None, progress) -> None:
    """One finished future into the table (a future that raised is an error row)."""
    try:
        answer = fut.result()
        row = answer["row"]
    except Exception as exc:  # the worker died or could not run the task at all
        row = _worker_error_row(task, f"{type(exc).__name__}: {exc}")
        answer = {"recording_bytes": None}
    if answer.get("recording_bytes") is not None and out is not None:
        path = out.resolve() / "recordings" / f"{task.case_id}.rrd"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(answer["recording_bytes"])
        row["recording"] = str(path)
    results.put(row)
    results.save()
    progress.update(row)


def _worker_error_row(task: CaseTask, reason: str) -> dict:
    return {
        "case_id": task.case_id,
        "campaign": task.campaign,
        "index": task.index,
        **{f"axis.{k}": json.dumps(v) if isinstance(v, list) else v for k, v in task.axes.items()},
        "result": "error",
        "reason": f"worker: {reason}",
        "seed": task.spec.get("seed"),
        "fly_args": json.dumps(fly_args(task.spec)),
        "case_json": json.dumps(task.spec, sort_keys=True),
        "config_json": json.dumps(task.config_texts, sort_keys=True),
    }


def print_cases(campaign: Campaign, results: ResultsTable) -> None:
    """``--dry-run``: one line per case (id, done or to fly, axes, trajectory)."""
    print(f"campaign {campaign.name}: {len(campaign.cases)} cases ({campaign.path})")
    for case in campaign.cases:
        state = "done" if results.finished(case.case_id) else "todo"
        axes = " ".join(f"{k}={json.dumps(v)}" for k, v in case.axes.items())
        t = case.spec["trajectory"]
        print(f"{case.case_id}  {state}  {axes}  [{t['kind']} {t.get('duration', '')} s]")


def _rerun(args) -> int:
    if not args.out:
        return _usage("--rerun needs --out DIR (the campaign's results directory)")
    out = Path(args.out)
    results = ResultsTable(out)
    row = results.rows.get(args.rerun)
    if row is None:
        return _usage(f"{out}: no row with case_id {args.rerun}")
    root = (out / "reruns").resolve()
    task = rerun_task(row, str(root / "cases"), str(root / "recordings"))
    new = run_case(task)["row"]
    same = {c: (row.get(c), new.get(c)) for c in DETERMINISTIC_COLUMNS}
    differ = {c: v for c, v in same.items() if v[0] != v[1]}
    print(json.dumps({"case_id": args.rerun, "row": new, "differs": differ}, default=str))
    _eprint(
        f"rerun {args.rerun}: "
        + (
            "identical in " + ", ".join(DETERMINISTIC_COLUMNS)
            if not differ
            else f"differs: {differ}"
        )
    )
    return EXIT_OK if not differ else EXIT_CASE_ERRORS


class Progress:
    """Cases done, failed, the ETA, cases per hour and the share of the workers' time spent
    flying (flight wall time / (elapsed x workers)) on stderr: one rewritten line on a
    terminal, else a line per finished case."""

    def __init__(self, total: int, workers: int = 1, stream=None):
        self.total, self.done, self.failed, self.errors = total, 0, 0, 0
        self.workers = max(1, workers)
        self.flying_s = 0.0  # the flights' wall time, summed over the cases done
        self.stacks: dict[str, int] = {}  # cases per stack kind (warm / fresh)
        self.stream = stream or sys.stderr
        self.t0 = time.monotonic()
        self.tty = self.stream.isatty()

    def update(self, row: dict) -> None:
        self.done += 1
        self.failed += not success(row)
        self.errors += row.get("result") == "error"
        self.flying_s += float(row.get("wall_s") or 0.0)
        stack = row.get("stack") or "?"
        self.stacks[stack] = self.stacks.get(stack, 0) + 1
        elapsed = time.monotonic() - self.t0
        eta = elapsed / self.done * (self.total - self.done)
        width = 24
        filled = round(width * self.done / max(self.total, 1))
        line = (
            f"[{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total} done, "
            f"{self.failed} failed ({self.errors} errors), ETA {_hms(eta)}, {self.rates()}"
        )
        if self.tty:
            self.stream.write("\r" + line)
        else:
            what = row.get("result")
            self.stream.write(f"{line}  | {row['case_id']} {what}\n")
        self.stream.flush()

    def rates(self) -> str:
        """``<N> cases/h, <P>% flying`` so far."""
        elapsed = max(time.monotonic() - self.t0, 1e-9)
        share = self.flying_s / (elapsed * self.workers)
        return f"{self.done / elapsed * 3600:.0f} cases/h, {100 * share:.0f}% flying"

    def summary(self) -> str:
        """The run's throughput in one sentence (stderr and report.md)."""
        elapsed = time.monotonic() - self.t0
        stacks = ", ".join(f"{n} on {kind} stacks" for kind, n in sorted(self.stacks.items()))
        return (
            f"{self.done} cases in {elapsed:.1f} s on {self.workers} worker(s): {self.rates()} "
            f"of the workers' time ({stacks or 'none'})"
        )

    def close(self) -> None:
        if self.tty and self.done:
            self.stream.write("\n")
            self.stream.flush()


def _hms(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


def _usage(message: str) -> int:
    _eprint(f"tandem-gcs campaign: error: {message}")
    return EXIT_USAGE


def _eprint(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def main(argv=None) -> int:
    """``python -m ground.campaign.runner`` (the same as ``tandem-gcs campaign``)."""
    import argparse

    parser = argparse.ArgumentParser(
        prog="tandem-gcs campaign", description=__doc__.splitlines()[0]
    )
    add_arguments(parser)
    return run_campaign(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
