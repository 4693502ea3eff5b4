"""Running a campaign: one Dask task per case, rows streamed to the result file.

A ``distributed.LocalCluster`` (one single-threaded worker process per core, on
127.0.0.1) by default, or any running Dask scheduler by address, used unchanged: msplab
submits one task per case (:func:`run_case`) and writes the rows as they complete; Dask
does all the scheduling. A case's controllers run one after the other on the same plant
and seed; a controller that raises is recorded as failed (its error in the row) and the
campaign goes on. Nothing keeps a run's samples: a task returns one row of metrics.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import time
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable

from msplab import twin
from msplab.campaign.cases import case, flat_values, n_cases
from msplab.campaign.results import ResultStore, read
from msplab.campaign.spec import CampaignSpec, from_json
from msplab.campaign.variables import CampaignError, plant
from msplab.platform.scenarios import get_scenario, run_scenario

FLUSH_ROWS = 10
"""Rows per part file at most."""
CONNECT_TIMEOUT = 20.0
"""How long to wait for a scheduler, s."""
FLUSH_SECONDS = 5.0
"""A part is written at least this often while cases complete, s."""


@lru_cache(maxsize=4)
def _spec(spec_json: str) -> CampaignSpec:
    return from_json(spec_json)


def _metrics(label: str, summary: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {
        f"{label}.fallbacks": int(sum(summary["fallbacks"].values())),
        f"{label}.margin_violation_mm": float(summary["margin_violation_mm"]),
    }
    if "lockdowns" in summary:
        row[f"{label}.lockdowns"] = summary["lockdowns"]
    for axis, values in summary["axes"].items():
        row.update({f"{label}.{axis}.{name}": float(v) for name, v in values.items()})
    for valve, values in summary["valves"].items():
        row.update({f"{label}.valve.{valve}.{name}": float(v) for name, v in values.items()})
    return row


def run_case(spec_json: str, k: int) -> dict[str, Any]:
    """Case ``k`` of the campaign in ``spec_json``, every controller; one result row.

    Parameters
    ----------
    spec_json : str
        :meth:`CampaignSpec.to_json` (the task's whole input, so any worker can run it).
    k : int
        Case number.

    Returns
    -------
    dict
        The row (see :mod:`msplab.campaign.results` for the columns).
    """
    start = time.perf_counter()
    spec = _spec(spec_json)
    c = case(spec, k)
    row: dict[str, Any] = {"case": c.case, "seed": c.seed, "scenario": c.scenario, **flat_values(c.values)}
    try:
        plant_params, options = plant(spec.params, c.values)
        setup_error = None
    except Exception as err:  # an impossible plant (e.g. Coulomb above static friction) fails every controller
        setup_error = f"{type(err).__name__}: {err}"
    for ctrl in spec.controllers:
        t0 = time.perf_counter()
        error = setup_error
        if error is None:
            try:
                result = run_scenario(
                    c.scenario, ctrl.name, spec.params, spec.duration,
                    plant_params=plant_params, twin_options={**options, "seed": c.seed}, **ctrl.options,
                )
                row.update(_metrics(ctrl.label, result.summary))
            except Exception as err:  # recorded in the row; the campaign goes on
                error = f"{type(err).__name__}: {err}"
        row[f"{ctrl.label}.status"] = "ok" if error is None else "failed"
        row[f"{ctrl.label}.error"] = error
        row[f"{ctrl.label}.wall_s"] = time.perf_counter() - t0
    row["wall_s"] = time.perf_counter() - start
    return row


def _warm_cache(spec: CampaignSpec) -> None:
    """Compile the twins the campaign needs once, here, before the workers load them."""
    kinds = {get_scenario(name).kind for name in spec.scenarios}
    if "single" in kinds:
        twin.single(spec.params)
    if "platform" in kinds:
        twin.platform(spec.params)


def local_cluster(workers: int | None):
    """A LocalCluster of ``workers`` single-threaded processes (default: one per core) on 127.0.0.1."""
    from distributed import LocalCluster

    n = workers if workers is not None else (os.cpu_count() or 1)
    return LocalCluster(
        n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
        dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR,
    )


def run_campaign(
    spec: CampaignSpec,
    out: str | Path,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    progress: bool = False,
    say: Callable[[str], None] = lambda text: print(text, file=sys.stderr),
) -> dict[str, Any]:
    """Run every case of ``spec`` not yet in ``out`` on Dask; rows go to ``out`` (Parquet).

    Parameters
    ----------
    spec : CampaignSpec
    out : str or Path
        Result file (see :mod:`msplab.campaign.results`).
    workers : int or None
        Worker processes of the LocalCluster (None: one per core); not with ``scheduler``.
    scheduler : str or None
        Address of a running Dask scheduler (``tcp://host:port``) to use instead.
    resume : bool
        Skip the cases already in ``out`` (and its parts); False refuses an existing ``out``.
    progress : bool
        Show a tqdm bar.
    say : callable
        Where the dashboard address and the cluster line go.

    Returns
    -------
    dict
        ``cases`` (total), ``run`` (this call), ``skipped`` (already there), ``failed``
        (rows with a failed controller, this call), ``wall_s``, ``cases_per_s``, ``workers``,
        ``dashboard`` (or None), ``out``.
    """
    from distributed import Client, as_completed

    store = ResultStore(out, spec, resume)
    total = n_cases(spec)
    todo = [k for k in range(total) if k not in store.done]
    spec_json = spec.to_json()
    _warm_cache(spec)
    cluster = local_cluster(workers) if scheduler is None else None
    start = time.perf_counter()
    failed = 0
    rows: list[dict] = []
    try:
        try:
            client = Client(cluster if cluster is not None else scheduler, timeout=CONNECT_TIMEOUT)
        except OSError as err:
            raise CampaignError(f"--scheduler {scheduler}: cannot connect ({err})") from None
        with client:
            n_workers = len(client.scheduler_info()["workers"])
            dashboard = client.dashboard_link if cluster is not None else None
            where = f"LocalCluster, {n_workers} worker processes" if cluster is not None else f"scheduler {scheduler}, {n_workers} workers"
            say(f"campaign: {len(todo)} of {total} cases to run on {where}"
                + (f"; dashboard {dashboard}" if dashboard else ""))
            bar = None
            if progress:
                from tqdm import tqdm

                bar = tqdm(total=len(todo), desc="campaign", unit="case")
            flushed = time.perf_counter()
            try:
                for _, row in as_completed(client.map(run_case, [spec_json] * len(todo), todo, pure=False),
                                           with_results=True):
                    rows.append(row)
                    failed += any(row[f"{label}.status"] != "ok" for label in spec.labels)
                    if bar is not None:
                        bar.update(1)
                    if len(rows) >= FLUSH_ROWS or time.perf_counter() - flushed > FLUSH_SECONDS:
                        store.append(rows)
                        rows, flushed = [], time.perf_counter()
            finally:
                store.append(rows)  # what finished is kept, even on an interrupt
                if bar is not None:
                    bar.close()
    finally:
        if cluster is not None:
            cluster.close()
    table = store.finish()
    wall = time.perf_counter() - start
    return {
        "out": str(out), "cases": total, "run": len(todo), "skipped": total - len(todo), "failed": failed,
        "rows": table.num_rows, "wall_s": wall, "cases_per_s": len(todo) / wall if wall > 0 else None,
        "workers": n_workers, "dashboard": dashboard,
    }


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return a == b


def rerun(path: str | Path, k: int) -> dict[str, Any]:
    """Run case ``k`` of the result file ``path`` again, here, and compare it with its row.

    Returns
    -------
    dict
        ``case``, ``seed``, ``scenario``, ``values`` (the varied columns), ``same`` (every
        column but the wall times equal), ``differences`` (column -> file and rerun values)
        and ``row`` (the rerun's row).
    """
    table, spec = read(path)
    cases = table.column("case").to_pylist()
    if k not in cases:
        raise CampaignError(f"{path}: no case {k}; the file holds {len(cases)} cases "
                            f"({min(cases) if cases else '-'}..{max(cases) if cases else '-'})")
    stored = table.slice(cases.index(k), 1).to_pylist()[0]
    row = run_case(spec.to_json(), k)
    differences = {
        name: {"file": stored.get(name), "rerun": row.get(name)}
        for name in sorted(set(stored) | set(row))
        if not name.endswith("wall_s") and not _same(stored.get(name), row.get(name))
        and not (name not in row and stored.get(name) is None)
    }
    return {
        "case": k, "seed": row["seed"], "scenario": row["scenario"],
        "values": {n: v for n, v in row.items() if n.startswith("param.")},
        "same": not differences, "differences": differences, "row": row,
    }
