"""The campaign's result file: one Parquet row per case, written as cases finish.

Rows stream into part files next to the result (``FILE.parquet.parts/part-*.parquet``),
each written whole under a temporary name and renamed into place, so a killed campaign
leaves only complete parts. When the campaign ends the parts and any earlier result are
merged into ``FILE.parquet`` (sorted by case) and the parts removed. ``--resume`` skips
every case found in the file or in the parts; the spec is stored in the file's metadata
(key ``msplab.campaign``) and a resume must use the same one.

Columns: ``case``, ``seed``, ``scenario``, ``wall_s``, the varied values ``param.NAME``
(``param.NAME.pI`` per cylinder), and per controller label ``L``: ``L.status`` (``ok`` or
``failed``), ``L.error`` (the exception, if failed), ``L.wall_s``, ``L.fallbacks`` (samples
a controller fell back, all reasons), ``L.margin_violation_mm``,
``L.lockdowns`` (platform), ``L.AXIS.METRIC`` (``rms_mm``, ``rms_aligned_mm``, ``delay_s``,
``peak_mm``, ``peak_aligned_mm``; ``*_deg`` for pitch and roll) and
``L.valve.VALVE.METRIC`` (``reversals_per_s``, ``chatter_s``, ``chatter_fraction``,
``closed_fraction``).
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from msplab.campaign.spec import CampaignSpec, from_json
from msplab.campaign.variables import CampaignError

SPEC_KEY = b"msplab.campaign"
"""Parquet metadata key of the campaign's spec (JSON)."""

_STRINGS = ("scenario", "status", "error")
_INTEGERS = ("case", "seed", "fallbacks", "lockdowns")


def column_type(name: str) -> pa.DataType:
    """A result column's type, by its last dotted part: strings, integers, else float64."""
    last = name.rsplit(".", 1)[-1]
    if last in _STRINGS:
        return pa.string()
    if last in _INTEGERS:
        return pa.int64()
    return pa.float64()


def rows_table(rows: list[dict], spec: CampaignSpec) -> pa.Table:
    """Rows as a table with the result columns' types and the spec in its metadata."""
    names = list(dict.fromkeys(name for row in rows for name in row))
    schema = pa.schema([pa.field(n, column_type(n)) for n in names], metadata={SPEC_KEY: spec.to_json()})
    return pa.Table.from_pylist(rows, schema=schema)


def parts_dir(out: Path) -> Path:
    """Where the rows of a running campaign stream to."""
    return out.with_name(out.name + ".parts")


def read(path: str | Path) -> tuple[pa.Table, CampaignSpec]:
    """A result file and its campaign spec."""
    path = Path(path)
    if not path.exists():
        raise CampaignError(f"{path}: no such result file")
    try:
        table = pq.read_table(path)
    except pa.ArrowInvalid as err:
        raise CampaignError(f"{path}: not a Parquet result file ({err})") from None
    meta = table.schema.metadata or {}
    if SPEC_KEY not in meta:
        raise CampaignError(f"{path}: no campaign spec in its metadata (not written by msplab campaign run)")
    return table, from_json(meta[SPEC_KEY].decode())


class ResultStore:
    """Streams a campaign's rows to Parquet parts and merges them into the result file.

    Parameters
    ----------
    out : Path
        The result file.
    spec : CampaignSpec
        The campaign (stored in the metadata; a resume must match it).
    resume : bool
        Continue the campaign in ``out`` and its parts; False refuses an existing ``out``.
    """

    def __init__(self, out: str | Path, spec: CampaignSpec, resume: bool) -> None:
        self.out, self.spec = Path(out), spec
        self.parts = parts_dir(self.out)
        existing = [self.out] if self.out.exists() else []
        existing += sorted(self.parts.glob("part-*.parquet")) if self.parts.exists() else []
        if existing and not resume:
            raise CampaignError(
                f"{existing[0]} exists: give --resume to continue that campaign, or another --out"
            )
        self.done: set[int] = set()
        for path in existing:
            meta = pq.read_schema(path).metadata or {}
            stored = meta.get(SPEC_KEY, b"").decode()
            if stored != spec.to_json():
                raise CampaignError(
                    f"{path}: written by another campaign spec; --resume needs the same spec "
                    f"(file, flags and seed) as the run that wrote it"
                )
            self.done.update(pq.read_table(path, columns=["case"]).column("case").to_pylist())
        self._count = 0

    def append(self, rows: list[dict]) -> None:
        """Write ``rows`` as one part (atomic); nothing if empty."""
        if not rows:
            return
        self.parts.mkdir(parents=True, exist_ok=True)
        self._count += 1
        name = f"part-{time.time_ns()}-{os.getpid()}-{self._count}.parquet"
        tmp = self.parts / f".{name}.tmp"
        pq.write_table(rows_table(rows, self.spec), tmp)
        os.replace(tmp, self.parts / name)
        self.done.update(int(r["case"]) for r in rows)

    def finish(self) -> pa.Table:
        """Merge the result file and the parts into the result file (sorted by case); remove the parts."""
        sources = ([self.out] if self.out.exists() else []) + (
            sorted(self.parts.glob("part-*.parquet")) if self.parts.exists() else []
        )
        tables = [pq.read_table(p) for p in sources]
        if tables:
            table = pa.concat_tables(tables, promote_options="default")
        else:
            table = rows_table([], self.spec)
        table = table.sort_by("case") if table.num_rows else table
        table = table.replace_schema_metadata({SPEC_KEY: self.spec.to_json()})
        tmp = self.out.with_name(f".{self.out.name}.tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, self.out)
        if self.parts.exists():
            shutil.rmtree(self.parts)
        return table
