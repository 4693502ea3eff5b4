"""The cases of a campaign: every scenario x grid point x random draw, each with its own seed.

Case ``k`` (numbered from 0 in the order scenario, grid point, draw) draws its random
values and seeds its twin (encoder noise, lost frames) from
``numpy.random.SeedSequence([spec.seed, k])`` only, so a case is the same whether it runs
first, last, alone (``msplab campaign rerun``) or after a resume.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy import stats

from msplab.campaign.spec import CampaignSpec, Variation

N_CYLINDERS = 3


@dataclass(frozen=True)
class Case:
    """One case: a scenario on one varied plant, run by every controller.

    Attributes
    ----------
    case : int
        Its number in the campaign.
    seed : int
        Seed of its twin (encoder noise, lost frames), from the case's SeedSequence.
    scenario : str
    values : dict
        Variable name -> value (SI), or a tuple of three per-cylinder values.
    """

    case: int
    seed: int
    scenario: str
    values: dict


def _draw(v: Variation, rng: np.random.Generator, size: int) -> np.ndarray:
    if v.kind == "uniform":
        return rng.uniform(v.low, v.high, size)
    # normal clipped to [low, high]: a truncated normal, so the clip bounds are never piled up
    a, b = (v.low - v.mean) / v.std, (v.high - v.mean) / v.std
    return stats.truncnorm.rvs(a, b, loc=v.mean, scale=v.std, size=size, random_state=rng)


def column(name: str, cylinder: int | None = None) -> str:
    """Result column of a varied value: ``param.NAME`` or ``param.NAME.pI`` (cylinder I = 1..3)."""
    return f"param.{name}" if cylinder is None else f"param.{name}.p{cylinder + 1}"


def flat_values(values: dict) -> dict[str, float]:
    """A case's values as result columns (:func:`column`)."""
    out = {}
    for name, value in values.items():
        if isinstance(value, tuple):
            out.update({column(name, i): float(v) for i, v in enumerate(value)})
        else:
            out[column(name)] = float(value)
    return out


def n_cases(spec: CampaignSpec) -> int:
    """Number of cases of ``spec``."""
    grid = [len(v.values) for v in spec.variations if v.kind == "grid"]
    return len(spec.scenarios) * int(np.prod(grid, dtype=int)) * spec.cases


def case(spec: CampaignSpec, k: int) -> Case:
    """Case ``k`` of ``spec`` (0 <= k < :func:`n_cases`)."""
    total = n_cases(spec)
    if not 0 <= k < total:
        raise IndexError(f"case {k}: the campaign has cases 0..{total - 1}")
    grids = [v for v in spec.variations if v.kind == "grid"]
    points = list(itertools.product(*[range(len(v.values)) for v in grids]))
    per_scenario = len(points) * spec.cases
    scenario = spec.scenarios[k // per_scenario]
    point = points[(k % per_scenario) // spec.cases]
    sequence = np.random.SeedSequence([spec.seed, k])
    draw_seq, twin_seq = sequence.spawn(2)
    rng = np.random.default_rng(draw_seq)
    values: dict = {}
    grid_at = dict(zip((v.name for v in grids), point))
    for v in spec.variations:
        size = N_CYLINDERS if v.per_cylinder else 1
        if v.kind == "grid":
            drawn = np.full(size, v.values[grid_at[v.name]])
        else:
            drawn = _draw(v, rng, size)
        values[v.name] = tuple(float(x) for x in drawn) if v.per_cylinder else float(drawn[0])
    return Case(k, int(twin_seq.generate_state(1)[0]), scenario, values)


def design(spec: CampaignSpec) -> list[Case]:
    """Every case of ``spec``, in order."""
    return [case(spec, k) for k in range(n_cases(spec))]
