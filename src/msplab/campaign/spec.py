"""A campaign's specification: scenarios, controllers, what varies and how, the number of cases.

Campaign file (TOML)::

    cases = 200            # random draws (per grid point if a grid is given)
    seed = 1               # the campaign's seed; case k's seed derives from (seed, k)
    duration = 10.0        # s, optional (default: each scenario's own)
    params = "thesis"      # nominal set the controllers are designed on (a preset name)
    scenarios = ["sine-1.2"]

    [[controllers]]
    name = "slmc"          # any make_controller name
    label = "slmc-phi250"  # column prefix in the results (default: the name)
    options = { phi = 250.0 }

    [vary.mass]                           # uniform on [low, high]
    uniform = [15.0, 25.0]
    [vary.supply_pressure]                # normal, clipped to [low, high] if given
    normal = { mean = 7.0e5, std = 0.3e5, low = 6.0e5, high = 8.0e5 }
    [vary.valve_null]                     # one draw per cylinder on the platform
    uniform = [-0.2, 0.0]
    per_cylinder = true
    [vary.friction_scale]                 # every case at each listed value
    grid = [0.8, 1.0, 1.5]

Flags give the same (:func:`from_flags`); ``--vary NAME=LOW:HIGH`` is a uniform draw.
Values are in SI units (see :data:`msplab.campaign.variables.VARIABLES`).
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

from msplab.campaign.variables import VARIABLES, CampaignError, check_value, get_variable
from msplab.models.parameters import Parameters, from_dict, preset, preset_names, to_dict
from msplab.platform.controller import controller_names
from msplab.platform.scenarios import get_scenario

DISTRIBUTIONS = ("uniform", "normal", "grid")
"""How a variable may be drawn."""


@dataclass(frozen=True)
class ControllerSpec:
    """One controller of the campaign: a :func:`~msplab.platform.make_controller` name with options."""

    name: str
    label: str
    options: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Variation:
    """How one variable is drawn.

    Attributes
    ----------
    name : str
        A :data:`~msplab.campaign.variables.VARIABLES` name.
    kind : str
        ``"uniform"`` (on [low, high]), ``"normal"`` (mean, std; clipped to [low, high]) or
        ``"grid"`` (every case at each of ``values``).
    low, high : float
        Range of a uniform draw, or the clip of a normal one (may be infinite).
    mean, std : float
        Of a normal draw.
    values : tuple of float
        Grid values.
    per_cylinder : bool
        Draw once per platform cylinder.
    """

    name: str
    kind: str
    low: float = -math.inf
    high: float = math.inf
    mean: float = math.nan
    std: float = math.nan
    values: tuple[float, ...] = ()
    per_cylinder: bool = False


@dataclass(frozen=True)
class CampaignSpec:
    """Everything a campaign runs; see the module docstring.

    Attributes
    ----------
    scenarios : tuple of str
        Scenario names (:func:`msplab.platform.scenarios.scenario_names`).
    controllers : tuple of ControllerSpec
        Every controller runs every case (the same plant and seed).
    variations : tuple of Variation
    cases : int
        Random draws per grid point and scenario.
    seed : int
        The campaign's seed.
    duration : float or None
        Run length, s (None: each scenario's own).
    params : Parameters
        The nominal set the controllers are designed on (and the plant's starting point).
    """

    scenarios: tuple[str, ...]
    controllers: tuple[ControllerSpec, ...]
    variations: tuple[Variation, ...] = ()
    cases: int = 100
    seed: int = 0
    duration: float | None = None
    params: Parameters = field(default_factory=preset)

    def __post_init__(self) -> None:
        if not self.scenarios:
            raise CampaignError("campaign: no scenarios; give at least one")
        for name in self.scenarios:
            get_scenario(name)  # ScenarioError lists the names
        if not self.controllers:
            raise CampaignError("campaign: no controllers; give at least one")
        allowed = controller_names()
        labels = [c.label for c in self.controllers]
        for c in self.controllers:
            if c.name not in allowed:
                raise CampaignError(f"controller {c.label!r}: unknown controller {c.name!r}; allowed: {', '.join(allowed)}")
        dupes = sorted({label for label in labels if labels.count(label) > 1})
        if dupes:
            raise CampaignError(f"controller labels {dupes} appear twice: give each controller its own label")
        bad = [label for label in labels if "." in label or not label]
        if bad:
            raise CampaignError(f"controller labels {bad}: must be non-empty and contain no '.'")
        names = [v.name for v in self.variations]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise CampaignError(f"parameters {dupes} are varied twice")
        if not (isinstance(self.cases, int) and self.cases >= 1):
            raise CampaignError(f"cases = {self.cases!r}: must be an integer >= 1")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise CampaignError(f"seed = {self.seed!r}: must be an integer >= 0")
        if self.duration is not None and not (math.isfinite(self.duration) and self.duration > 0):
            raise CampaignError(f"duration = {self.duration!r} s: must be a finite number > 0")

    @property
    def labels(self) -> list[str]:
        """Controller labels, in order."""
        return [c.label for c in self.controllers]

    def to_json(self) -> str:
        """The spec as JSON (stored in the result file; :func:`from_json` reads it back)."""
        data = asdict(self)
        data["params"] = to_dict(self.params)
        return json.dumps(data, allow_nan=True)


def from_json(text: str) -> CampaignSpec:
    """Inverse of :meth:`CampaignSpec.to_json`."""
    data = json.loads(text)
    return CampaignSpec(
        scenarios=tuple(data["scenarios"]),
        controllers=tuple(ControllerSpec(**c) for c in data["controllers"]),
        variations=tuple(Variation(**{**v, "values": tuple(v["values"])}) for v in data["variations"]),
        cases=data["cases"],
        seed=data["seed"],
        duration=data["duration"],
        params=from_dict(data["params"], "campaign params"),
    )


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise CampaignError(f"{where} = {value!r}: must be a finite number")
    return float(value)


def variation(name: str, table: dict[str, Any], where: str) -> Variation:
    """A :class:`Variation` from its TOML table (``uniform``, ``normal`` or ``grid``, ``per_cylinder``)."""
    var = get_variable(name, f"{where}: ")
    kinds = [k for k in DISTRIBUTIONS if k in table]
    unknown = sorted(set(table) - {*DISTRIBUTIONS, "per_cylinder"})
    if unknown or len(kinds) != 1:
        raise CampaignError(
            f"{where}: give exactly one of {', '.join(DISTRIBUTIONS)} (and optionally per_cylinder)"
            + (f"; unknown keys {unknown}" if unknown else "")
        )
    kind = kinds[0]
    per_cylinder = table.get("per_cylinder", False)
    if not isinstance(per_cylinder, bool):
        raise CampaignError(f"{where}.per_cylinder = {per_cylinder!r}: must be true or false")
    if per_cylinder and var.per_cylinder is None:
        allowed = [v.name for v in VARIABLES.values() if v.per_cylinder]
        raise CampaignError(f"{where}.per_cylinder: {name} is one value for all cylinders; per cylinder: {', '.join(allowed)}")
    spec = table[kind]
    at = f"{where}.{kind}"
    if kind == "uniform":
        if not (isinstance(spec, list) and len(spec) == 2):
            raise CampaignError(f"{at} = {spec!r}: must be [low, high] in {var.unit}")
        low, high = (_number(x, at) for x in spec)
        if not low <= high:
            raise CampaignError(f"{at} = {spec!r}: low must not exceed high")
        for x in (low, high):
            check_value(var, x, f"{at}: ")
        return Variation(name, kind, low=low, high=high, per_cylinder=per_cylinder)
    if kind == "normal":
        if not isinstance(spec, dict) or not {"mean", "std"} <= set(spec) or set(spec) - {"mean", "std", "low", "high"}:
            raise CampaignError(f"{at} = {spec!r}: must be {{mean, std[, low, high]}} in {var.unit}")
        mean, std = _number(spec["mean"], f"{at}.mean"), _number(spec["std"], f"{at}.std")
        if std <= 0:
            raise CampaignError(f"{at}.std = {std!r}: must be > 0")
        low = _number(spec["low"], f"{at}.low") if "low" in spec else var.low
        high = _number(spec["high"], f"{at}.high") if "high" in spec else var.high
        for key, x in (("mean", mean), ("low", low), ("high", high)):
            check_value(var, x, f"{at}.{key}: ")
        if not low <= mean <= high:
            raise CampaignError(f"{at}: mean {mean!r} must lie within [low, high] = [{low!r}, {high!r}]")
        return Variation(name, kind, low=low, high=high, mean=mean, std=std, per_cylinder=per_cylinder)
    if not (isinstance(spec, list) and spec):
        raise CampaignError(f"{at} = {spec!r}: must be a non-empty list of values in {var.unit}")
    values = tuple(_number(x, f"{at}[{i}]") for i, x in enumerate(spec))
    for i, x in enumerate(values):
        check_value(var, x, f"{at}[{i}]: ")
    return Variation(name, kind, values=values, per_cylinder=per_cylinder)


def _controllers(items: Any, where: str) -> tuple[ControllerSpec, ...]:
    if not isinstance(items, list) or not items:
        raise CampaignError(f"{where}: must be a non-empty list of {{name, label, options}} tables")
    out = []
    for i, item in enumerate(items):
        at = f"{where}[{i}]"
        if not isinstance(item, dict) or "name" not in item or set(item) - {"name", "label", "options"}:
            raise CampaignError(f"{at} = {item!r}: must be a table with name and optionally label and options")
        options = item.get("options", {})
        if not isinstance(options, dict):
            raise CampaignError(f"{at}.options = {options!r}: must be a table")
        out.append(ControllerSpec(str(item["name"]), str(item.get("label", item["name"])), dict(options)))
    return tuple(out)


def _params(value: Any, where: str) -> Parameters:
    if not isinstance(value, str) or value not in preset_names():
        raise CampaignError(f"{where} = {value!r}: must be a preset name ({', '.join(preset_names())})")
    return preset(value)


SPEC_KEYS = ("cases", "seed", "duration", "params", "scenarios", "controllers", "vary")
"""Top-level keys of a campaign file."""


def from_toml(path: str | Path) -> CampaignSpec:
    """Read a campaign file; every error names the file and the key."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise CampaignError(f"{path}: not TOML ({err})") from None
    unknown = sorted(set(data) - set(SPEC_KEYS))
    if unknown:
        raise CampaignError(f"{path}: unknown keys {unknown}; allowed: {', '.join(SPEC_KEYS)}")
    scenarios = data.get("scenarios")
    if not (isinstance(scenarios, list) and scenarios and all(isinstance(s, str) for s in scenarios)):
        raise CampaignError(f"{path}: scenarios = {scenarios!r}: must be a non-empty list of scenario names")
    vary = data.get("vary", {})
    if not isinstance(vary, dict):
        raise CampaignError(f"{path}: vary must be a table of parameter tables")
    variations = []
    for name, table in vary.items():
        if not isinstance(table, dict):
            raise CampaignError(f"{path}: vary.{name} must be a table (uniform, normal or grid)")
        variations.append(variation(name, table, f"{path}: vary.{name}"))
    for key in ("cases", "seed"):
        if key in data and (isinstance(data[key], bool) or not isinstance(data[key], int)):
            raise CampaignError(f"{path}: {key} = {data[key]!r}: must be an integer")
    try:
        return CampaignSpec(
            scenarios=tuple(scenarios),
            controllers=_controllers(data.get("controllers", [{"name": "slmc"}]), f"{path}: controllers"),
            variations=tuple(variations),
            cases=data.get("cases", 100),
            seed=data.get("seed", 0),
            duration=_number(data["duration"], f"{path}: duration") if "duration" in data else None,
            params=_params(data.get("params", "thesis"), f"{path}: params"),
        )
    except CampaignError as err:
        raise CampaignError(f"{path}: {err}") from None


def parse_vary(text: str) -> Variation:
    """``NAME=LOW:HIGH`` (a uniform draw, SI units) from ``--vary``."""
    name, sep, rng = text.partition("=")
    low, colon, high = rng.partition(":")
    if not (sep and colon):
        raise CampaignError(f"--vary {text!r}: expected NAME=LOW:HIGH (e.g. mass=15:25)")
    try:
        values = [float(low), float(high)]
    except ValueError:
        raise CampaignError(f"--vary {text!r}: LOW and HIGH must be numbers") from None
    return variation(name.strip(), {"uniform": values}, f"--vary {name.strip()}")


def from_flags(
    base: CampaignSpec | None,
    scenario: str | None = None,
    controllers: Sequence[str] | None = None,
    cases: int | None = None,
    vary: Sequence[str] = (),
    duration: float | None = None,
    seed: int | None = None,
) -> CampaignSpec:
    """A spec from flags, over a campaign file's (``base``) where one is given.

    Flags replace the file's scenarios, controllers, cases, duration and seed; ``--vary``
    entries replace or add variations of the same name.
    """
    if base is None and scenario is None:
        raise CampaignError("campaign run: give a campaign file or --scenario NAME")
    variations = {v.name: v for v in (base.variations if base else ())}
    for text in vary:
        v = parse_vary(text)
        variations[v.name] = v
    ctrl = (
        tuple(ControllerSpec(name, name) for name in controllers) if controllers
        else base.controllers if base else (ControllerSpec("slmc", "slmc"),)
    )
    return CampaignSpec(
        scenarios=(scenario,) if scenario else base.scenarios,
        controllers=ctrl,
        variations=tuple(variations.values()),
        cases=cases if cases is not None else (base.cases if base else 100),
        seed=seed if seed is not None else (base.seed if base else 0),
        duration=duration if duration is not None else (base.duration if base else None),
        params=base.params if base else preset(),
    )
