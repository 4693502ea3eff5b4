"""Logs of a hardware run: the CAN traffic decoded through the DBC, and the decoded platform log.

Every run writes two files:

- the CAN log, by python-can's ``can.Logger`` (``.asc`` or ``.blf``), written frame by
  frame by :class:`~msplab.hardware.can_platform.BusEndpoint`;
- the platform log in the identification format (:mod:`msplab.identification.logs`:
  ``time_s, u_valve1_V, x1_m, ...``), from the run (:func:`platform_log`) or from a CAN
  log alone (:func:`read_can_log`), so ``msplab identify`` reads either.

A third file, the run record (:func:`write_run_record`, ``.npz``), keeps everything the
loop logged (references, status bits, events) for ``msplab monitor`` and ``msplab animate``.

Both pair the position measured at t_k with the valve the node held over [t_k, t_k+1),
which the node reports with its next position (``Position.valve_voltage``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Sequence

import can
import numpy as np

from msplab.hardware.firmware import SAMPLE_TIME
from msplab.hardware.loop import RunLog
from msplab.hardware.protocol import NODES, ProtocolError, decode, unwrap_tick
from msplab.identification.logs import Log, LogError, write_log


def platform_log(run: RunLog, source: str = "hardware run") -> tuple[Log, int]:
    """The run as an identification :class:`~msplab.identification.logs.Log`.

    The identification format has no gaps and no NaN, so a sample whose position or valve
    report never reached the PC carries the last value received (the run log itself keeps
    the NaN and the ``fresh`` flags); the count of such cells is returned with the log.

    Returns
    -------
    (Log, int)
        The log (N rows, n cylinders) and the number of held (filled-in) cells.
    """
    x = hold_last(run.y)
    u = hold_last(run.u_applied)
    held = int(np.isnan(run.y).sum() + np.isnan(run.u_applied).sum())
    first = int(np.argmax(np.all(np.isfinite(x) & np.isfinite(u), axis=1)))
    if not np.all(np.isfinite(x[first])) or not np.all(np.isfinite(u[first])):
        raise LogError(f"{source}: no sample with every cylinder's position and valve report")
    return Log(t=run.t[first:] - run.t[first], u_valve=u[first:], x=x[first:], source=source), held


def hold_last(a: np.ndarray) -> np.ndarray:
    """``a`` with each NaN replaced by the last finite value above it (axis 0; leading NaN stay)."""
    out = a.copy()
    for k in range(1, len(out)):
        gap = np.isnan(out[k])
        out[k, gap] = out[k - 1, gap]
    return out


def write_platform_log(run: RunLog, path: str | Path) -> int:
    """Write the run's platform log (``.csv`` or ``.npz``); returns the number of held cells."""
    log, held = platform_log(run, source=str(path))
    write_log(log, path)
    return held


def read_can_log(path: str | Path, cylinders: Sequence[int] | None = None) -> Log:
    """Decode a CAN log (``.asc``, ``.blf``, ...) into the identification log format.

    Takes the nodes' ``Position`` frames (the node side's log, or the PC's received
    frames); a duplicate sample is skipped, and only the samples every cylinder reported
    are kept, as one gap-free run.

    Parameters
    ----------
    path : str or Path
        CAN log file.
    cylinders : sequence of int or None
        Node ids to take (None: every node heard).

    Raises
    ------
    LogError
        If the file holds no complete run of positions.
    """
    path = Path(path)
    positions: dict[int, dict[int, tuple[float, float]]] = {}
    last: dict[int, int] = {}
    errors = 0
    for msg in can.LogReader(str(path)):
        try:
            frame = decode(msg)
        except ProtocolError:
            errors += 1
            continue
        if frame.name != "Position":
            continue
        node = frame.node
        tick = unwrap_tick(int(frame.signals["tick"]), last.get(node, 0))
        last[node] = tick
        positions.setdefault(node, {}).setdefault(
            tick, (float(frame.signals["position"]), float(frame.signals["valve_voltage"]))
        )
    nodes = tuple(n for n in (cylinders or NODES) if n in positions)
    if not nodes or (cylinders and len(nodes) != len(cylinders)):
        raise LogError(f"{path}: no Position frames of node(s) {list(cylinders or NODES)} ({errors} undecodable frames)")
    common = sorted(set.intersection(*(set(positions[n]) for n in nodes)))
    # row k needs the position of tick k and the valve reported at tick k + 1
    rows = [k for k in common if all(k + 1 in positions[n] for n in nodes)]
    if len(rows) < 2:
        raise LogError(f"{path}: fewer than 2 samples with a position of every node {list(nodes)}")
    rows = np.array(rows)
    breaks = np.flatnonzero(np.diff(rows) != 1)
    if breaks.size:  # the longest gap-free run
        edges = np.concatenate([[0], breaks + 1, [len(rows)]])
        longest = int(np.argmax(np.diff(edges)))
        rows = rows[edges[longest] : edges[longest + 1]]
    x = np.array([[positions[n][k][0] for n in nodes] for k in rows])
    u = np.array([[positions[n][k + 1][1] for n in nodes] for k in rows])
    return Log(t=(rows - rows[0]) * SAMPLE_TIME, u_valve=u, x=x, source=str(path))


RECORD_VERSION = 1
"""Version of the run record layout (:func:`write_run_record`)."""


def write_run_record(run: RunLog, path: str | Path, finished: bool = True) -> None:
    """Write everything a run did (every :class:`~msplab.hardware.loop.RunLog` field) as ``.npz``.

    This is what ``msplab monitor`` and ``msplab animate`` read; unlike the platform log it
    keeps the references, the NaN of samples that never arrived and the nodes' status bits.
    The file is replaced atomically (written beside it, then renamed), so a reader following
    a live run never sees half a file.

    Parameters
    ----------
    run : RunLog
    path : str or Path
        ``.npz`` file.
    finished : bool
        False while the run is still going (a live record).
    """
    path = Path(path)
    if path.suffix != ".npz":
        raise LogError(f"{path}: a run record is a .npz file")
    arrays = {name: getattr(run, name) for name in run.__dataclass_fields__ if isinstance(getattr(run, name), np.ndarray)}
    meta = {"version": RECORD_VERSION, "cylinders": list(run.cylinders), "faults": run.faults,
            "events": [[float(t), e] for t, e in run.events], "realtime": run.realtime,
            "finished": finished}
    tmp = path.with_name(path.name + ".part.npz")
    np.savez(tmp, meta=np.array(json.dumps(meta)), **arrays)
    os.replace(tmp, path)


def read_run_record(path: str | Path) -> tuple[RunLog, bool]:
    """Read a run record (:func:`write_run_record`).

    Returns
    -------
    (RunLog, bool)
        The run and whether it had finished when written.

    Raises
    ------
    LogError
        If the file is not a run record (names the missing field).
    """
    path = Path(path)
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as err:
        raise LogError(f"{path}: not a run record (.npz from msplab run --record): {err}") from None
    with data:
        if "meta" not in data.files:
            raise LogError(f"{path}: no 'meta' field: not a run record (msplab run --record writes them)")
        meta = json.loads(str(data["meta"]))
        if meta.get("version") != RECORD_VERSION:
            raise LogError(f"{path}: run record version {meta.get('version')!r}; this msplab reads {RECORD_VERSION}")
        fields = {}
        for name in RunLog.__dataclass_fields__:
            if name in ("cylinders", "faults", "events", "realtime"):
                continue
            if name not in data.files:
                raise LogError(f"{path}: field {name!r} missing from the run record")
            fields[name] = data[name]
    run = RunLog(cylinders=tuple(meta["cylinders"]), faults=meta["faults"],
                 events=[(t, e) for t, e in meta["events"]], realtime=bool(meta["realtime"]), **fields)
    return run, bool(meta["finished"])
