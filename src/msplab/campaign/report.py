"""What a campaign found: percentiles, worst cases, sensitivities and figures from its result file.

Per controller and metric (over the cases the controller finished): p5, p50, p95 (numpy's
linear interpolation) and the worst, the largest value (every metric is an error, a
delay or a valve activity: larger is worse). The worst cases per axis are ranked by its
delay-aligned RMS error, with their seeds for ``msplab campaign rerun``. The sensitivity
of a metric to a varied parameter is Spearman's rank correlation over the finished cases
(scipy.stats.spearmanr; None where either is constant).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from scipy import stats

from msplab.campaign.spec import CampaignSpec

PERCENTILES = (5, 50, 95)
"""Percentiles reported, %."""
WORST_CASES = 5
"""Worst cases listed per controller and axis."""
_NOT_METRICS = ("status", "error", "wall_s", "fallbacks", "lockdowns")


def _metric_names(table: pa.Table, label: str) -> list[str]:
    prefix = f"{label}."
    return [n[len(prefix):] for n in table.column_names
            if n.startswith(prefix) and n[len(prefix):] not in _NOT_METRICS]


def _param_columns(table: pa.Table) -> list[str]:
    return [n for n in table.column_names if n.startswith("param.")]


def _headline(metrics: list[str]) -> list[str]:
    """The delay-aligned RMS error of every axis (``AXIS.rms_aligned_mm`` / ``_deg``)."""
    return [m for m in metrics if not m.startswith("valve.") and ".rms_aligned_" in m]


def _column(table: pa.Table, name: str) -> np.ndarray:
    return np.asarray(table.column(name).to_numpy(zero_copy_only=False), float)


def _ok_rows(table: pa.Table, label: str) -> np.ndarray:
    return np.asarray([s == "ok" for s in table.column(f"{label}.status").to_pylist()])


def _sensitivity(x: np.ndarray, y: np.ndarray) -> float | None:
    if x.size < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return None
    rho = stats.spearmanr(x, y).statistic
    return None if not math.isfinite(rho) else float(rho)


def summarise(table: pa.Table, spec: CampaignSpec) -> dict[str, Any]:
    """The report as a JSON-ready dict.

    Returns
    -------
    dict
        ``cases``, ``scenarios``, ``parameters`` (varied columns), and per controller label
        under ``controllers``: ``ok``, ``failed``, ``errors`` (exception type -> ``count``
        and an ``example`` message),
        ``failed_cases`` (case, seed), ``metrics`` (name -> ``p5``, ``p50``, ``p95``,
        ``worst``, ``n``), ``worst_cases`` (headline metric -> list of case, seed,
        value and the varied values), ``sensitivity`` (metric -> parameter -> rho).
    """
    params = _param_columns(table)
    cases, seeds = table.column("case").to_pylist(), table.column("seed").to_pylist()
    values = {p: _column(table, p) for p in params}
    out: dict[str, Any] = {
        "cases": table.num_rows,
        "scenarios": sorted(set(table.column("scenario").to_pylist())),
        "parameters": params,
        "controllers": {},
    }
    for label in spec.labels:
        ok = _ok_rows(table, label)
        errors: dict[str, dict[str, Any]] = {}
        for err in np.asarray(table.column(f"{label}.error").to_pylist(), object)[~ok]:
            kind = str(err).split(":", 1)[0]
            entry_err = errors.setdefault(kind, {"count": 0, "example": err})
            entry_err["count"] += 1
        entry: dict[str, Any] = {
            "ok": int(ok.sum()), "failed": int((~ok).sum()), "errors": errors,
            "failed_cases": [{"case": cases[i], "seed": seeds[i]} for i in np.flatnonzero(~ok)],
            "metrics": {}, "worst_cases": {}, "sensitivity": {},
        }
        metrics = _metric_names(table, label)
        for name in metrics:
            y = _column(table, f"{label}.{name}")
            keep = ok & np.isfinite(y)
            if not keep.any():
                continue
            p = np.percentile(y[keep], PERCENTILES)
            entry["metrics"][name] = {**{f"p{q}": float(v) for q, v in zip(PERCENTILES, p)},
                                      "worst": float(y[keep].max()), "n": int(keep.sum())}
            entry["sensitivity"][name] = {c: _sensitivity(values[c][keep], y[keep]) for c in params}
        for name in _headline(metrics):
            y = _column(table, f"{label}.{name}")
            order = [i for i in np.argsort(-np.where(ok & np.isfinite(y), y, -np.inf)) if ok[i] and np.isfinite(y[i])]
            entry["worst_cases"][name] = [
                {"case": cases[i], "seed": seeds[i], "value": float(y[i]),
                 **{c: float(values[c][i]) for c in params}}
                for i in order[:WORST_CASES]
            ]
        out["controllers"][label] = entry
    return out


def text(report: dict[str, Any]) -> str:
    """The report for a terminal: headline metrics, worst cases, strongest sensitivities."""
    lines = [f"{report['cases']} cases of {', '.join(report['scenarios'])}; varied: "
             f"{', '.join(p.removeprefix('param.') for p in report['parameters']) or 'nothing'}"]
    for label, entry in report["controllers"].items():
        lines.append(f"{label}: {entry['ok']} ok, {entry['failed']} failed")
        for kind, err in entry["errors"].items():
            lines.append(f"  {err['count']} x {kind}, e.g. {err['example']}")
        for name, m in entry["metrics"].items():
            if name in entry["worst_cases"]:
                lines.append(f"  {name:<26} p5 {m['p5']:8.3f}  p50 {m['p50']:8.3f}  p95 {m['p95']:8.3f}  "
                             f"worst {m['worst']:8.3f}  (n {m['n']})")
                worst = entry["worst_cases"][name][:3]
                lines.append("    worst cases: " + ", ".join(f"#{w['case']} (seed {w['seed']}) {w['value']:.3f}" for w in worst))
                sens = {p: r for p, r in entry["sensitivity"][name].items() if r is not None}
                if sens:
                    top = sorted(sens.items(), key=lambda kv: -abs(kv[1]))[:3]
                    lines.append("    rank correlation: " + ", ".join(f"{p.removeprefix('param.')} {r:+.2f}" for p, r in top))
    return "\n".join(lines)


def plot(table: pa.Table, spec: CampaignSpec, report: dict[str, Any], directory: str | Path) -> list[Path]:
    """``distributions.png`` (each headline metric, controllers side by side) and
    ``sensitivity.png`` (each headline metric against each varied parameter); returns the paths."""
    from msplab.commands.common import pyplot

    plt = pyplot()
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    labels = spec.labels
    headline = sorted({m for e in report["controllers"].values() for m in e["worst_cases"]})
    paths = []
    if not headline:
        return paths
    fig, axes = plt.subplots(1, len(headline), figsize=(3.2 * len(headline) + 1, 3.6), squeeze=False)
    for ax, name in zip(axes[0], headline):
        data = []
        for label in labels:
            col = f"{label}.{name}"
            y = _column(table, col) if col in table.column_names else np.array([])
            ok = _ok_rows(table, label) if y.size else np.array([], bool)
            data.append(y[ok & np.isfinite(y)] if y.size else y)
        ax.boxplot(data, whis=(5, 95), showfliers=True)
        ax.set_xticks(range(1, len(labels) + 1), labels, rotation=20, fontsize=8)
        ax.set_title(name, fontsize=9)
    fig.suptitle(f"{report['cases']} cases: distributions (whiskers p5-p95)", fontsize=10)
    fig.tight_layout()
    paths.append(directory / "distributions.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)
    params = report["parameters"]
    if params:
        fig, axes = plt.subplots(len(headline), len(params), figsize=(3.0 * len(params) + 1, 2.6 * len(headline)),
                                 squeeze=False)
        for i, name in enumerate(headline):
            for j, param in enumerate(params):
                ax = axes[i, j]
                x = _column(table, param)
                for label in labels:
                    col = f"{label}.{name}"
                    if col not in table.column_names:
                        continue
                    y, ok = _column(table, col), _ok_rows(table, label)
                    rho = report["controllers"][label]["sensitivity"].get(name, {}).get(param)
                    ax.scatter(x[ok], y[ok], s=6, label=f"{label} (rho {rho:+.2f})" if rho is not None else label)
                ax.set_xlabel(param.removeprefix("param."), fontsize=8)
                if j == 0:
                    ax.set_ylabel(name, fontsize=8)
                ax.legend(fontsize=6)
        fig.tight_layout()
        paths.append(directory / "sensitivity.png")
        fig.savefig(paths[-1], dpi=100)
        plt.close(fig)
    return paths
