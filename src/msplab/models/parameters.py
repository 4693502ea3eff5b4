"""Parameter sets: thesis Appendix B (Tables B.1-B.3) and Table 7.1, as dataclasses.

Every model builder in :mod:`msplab.models` takes one of these dataclasses and returns
a ``casadi.Function``. All values are SI (m, s, kg, N, Pa, V, K); the field docs give the
thesis symbol and unit.

Presets
-------
``preset("thesis")``
    Tables B.1, B.2, B.3 and 7.1 as printed, with the valve dead band of
    :mod:`msplab.models.valve` (overlap and null offset) that makes the nonlinear model
    reproduce the thesis's K_v and valve offsets (see that module for the reasoning).
``preset("thesis-literal-valve")``
    The same, but with the thesis's literal valve law (5.1)-(5.2): a round orifice of
    diameter y_v = C_v (u_valve - 5), no overlap, no null offset.
``preset("mismatched")``
    A plant to run controllers designed on ``thesis`` against: the thesis's actuator with
    mass +30 %, friction x1.5 and a 6 bar supply (its design sections are the thesis's).

Parameter sets round-trip through JSON (:func:`save_json`, :func:`load_json`), which is
what identification writes. Construction validates every field and raises
:class:`ParameterError` naming the field, its value and what is allowed.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Mapping, Sequence

import casadi as ca

G = 9.81
"""Gravitational acceleration, m/s^2."""

SAMPLE_TIME = 0.01
"""Sample period of the nodes (encoder reading and valve-command hold), s (100 Hz)."""

VALVE_CLOSED = 5.0
"""Valve command of the closed (null) valve, V."""

Q_NOMINAL_MPYE = 2000.0 / 60000.0
"""MPYE-5-3/8 nominal flow, m^3/s of free air (2000 l/min ANR, 6 bar gauge supply, 1 bar drop)."""


class ParameterError(ValueError):
    """A parameter value is outside what the models accept."""


def require_positive(obj: Any, *names: str, error: type[ValueError] = ParameterError) -> None:
    """Raise ``error`` naming the first field of ``obj`` in ``names`` that is not a finite number > 0."""
    for name in names:
        value = getattr(obj, name)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise error(f"{type(obj).__name__}.{name} = {value!r}: must be a finite number > 0")


def require_non_negative(obj: Any, *names: str, error: type[ValueError] = ParameterError) -> None:
    """Raise ``error`` naming the first field of ``obj`` in ``names`` that is not a finite number >= 0."""
    for name in names:
        value = getattr(obj, name)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise error(f"{type(obj).__name__}.{name} = {value!r}: must be a finite number >= 0")


def require_at_most(
    obj: Any, limit: float, *names: str, strict: bool = False, unit: str = "",
    error: type[ValueError] = ParameterError,
) -> None:
    """Raise ``error`` naming the first field in ``names`` above ``limit`` (or at it, if ``strict``)."""
    for name in names:
        value = getattr(obj, name)
        if value > limit or (strict and value == limit):
            bound = "below" if strict else "at most"
            raise error(f"{type(obj).__name__}.{name} = {value!r}: must be {bound} {limit:g}{' ' + unit if unit else ''}")


def nominal_valve_constant(
    q_nominal: float = Q_NOMINAL_MPYE,
    p_upstream: float = 700000.0,
    p_downstream: float = 600000.0,
    p_atm: float = 101300.0,
    gas_constant: float = 287.0,
    temperature: float = 293.0,
    kappa: float = 1.4,
) -> float:
    """Valve constant C_v (m/V) of (5.1) sized to a datasheet nominal flow.

    The nominal flow rating of a pneumatic valve is the free-air volume flow (here
    2000 l/min for the MPYE-5-3/8) at 6 bar gauge supply with a 1 bar pressure drop.
    The mass flow is ``rho_n q_nominal`` with ``rho_n = P_a / (R T)`` (1.205 kg/m^3),
    and (5.4)-(5.6) at ``P_d/P_u = 6/7`` (subsonic, psi = 0.348) give the fully open
    orifice area

        A_max = rho_n q_n / (psi(6/7) P_u sqrt(2 / (R T))) = 3.38e-5 m^2

    (an equivalent diameter of 6.56 mm). With (5.2), ``A_max = pi/4 (5 C_v)^2`` at the
    full 5 V of spool command, so ``C_v = sqrt(4 A_max / pi) / 5 = 1.31e-3 m/V``.

    Parameters
    ----------
    q_nominal : float
        Nominal free-air flow, m^3/s.
    p_upstream, p_downstream : float
        Rating pressures (absolute), Pa.
    p_atm : float
        Atmospheric pressure, Pa (sets the free-air density).
    gas_constant, temperature, kappa : float
        R (J/(kg K)), T (K) and the specific heat ratio.

    Returns
    -------
    float
        C_v in m/V.
    """
    ratio = p_downstream / p_upstream
    psi = math.sqrt(kappa / (kappa - 1.0) * (ratio ** (2.0 / kappa) - ratio ** ((kappa + 1.0) / kappa)))
    rho_n = p_atm / (gas_constant * temperature)
    area = rho_n * q_nominal / (psi * p_upstream * math.sqrt(2.0 / (gas_constant * temperature)))
    return math.sqrt(4.0 * area / math.pi) / 5.0


@dataclass(frozen=True)
class ActuatorParameters:
    """One servo-pneumatic actuator: Table B.1, the valve, and the friction/contact model.

    Positions are measured from the retracted end (x = 0) to full extension (x = stroke);
    the thesis measures from mid-stroke, so its x_thesis = x - stroke/2. The chamber
    volumes V_0A, V_0B are the thesis's values at mid-stroke (dead volume included).
    """

    stroke: float = 1.2
    """L, cylinder stroke length, m."""
    area_A: float = 3.1172e-3
    """A_A, piston area on the cap side (chamber A, extends the rod), m^2."""
    area_B: float = 2.8031e-3
    """A_B, annular piston area on the rod side (chamber B), m^2."""
    area_rod: float = 0.3142e-3
    """A_r, piston rod cross-section, m^2."""
    volume_A0: float = 1.902e-3
    """V_0A, chamber A volume at mid-stroke including dead volume, m^3."""
    volume_B0: float = 1.713e-3
    """V_0B, chamber B volume at mid-stroke including dead volume, m^3."""
    P_atm: float = 101300.0
    """P_a, atmospheric pressure, Pa."""
    P_supply: float = 700000.0
    """P_s, supply pressure (absolute), Pa."""
    mass_piston: float = 20.0
    """M_p, piston rod assembly (moving) mass, kg."""
    mass_load: float = 0.0
    """M_L, external load mass, kg (adds M_L g to the load force)."""
    F_load: float = 200.0
    """F_L, external force at M_L = 0 (gravity on the rod assembly, vertical cylinder), N."""
    F_static: float = 19.0
    """F_sf, static (breakaway) friction force, N."""
    F_coulomb: float = 2.4
    """F_df, Coulomb (sliding) friction force, N."""
    beta: float = 350.0
    """beta, viscous friction coefficient, N s/m."""
    R: float = 287.0
    """R, gas constant of air, J/(kg K)."""
    T: float = 293.0
    """T, supply air temperature, K."""
    kappa: float = 1.4
    """kappa, specific heat ratio of air."""
    r_cr: float = 0.528
    """r_cr, critical pressure ratio P_d/P_u of (5.5)."""
    Cv: float = field(default_factory=nominal_valve_constant)
    """C_v, valve constant of (5.1), spool travel per volt, m/V (default: 2000 l/min rating)."""
    area_exponent: float = 1.0
    """Orifice area law A_v ~ opening^n: 2 is the thesis's round orifice (5.2), 1 a spool's metering edge."""
    u_overlap: float = 0.0
    """Valve dead band half-width (spool overlap) about the null, V."""
    u_null: float = 0.0
    """Valve null offset: the true closed point is 5 V + u_null, V."""
    u_edge: float = 0.0
    """Width over which a metering edge opens (rounded spool edge, radial clearance), V."""
    leak_fraction: float = 2.0e-4
    """Leakage area of every metering land, as a fraction of the fully open area."""
    r_laminar: float = 0.995
    """Pressure ratio above which the orifice flow is linearised to zero at equal pressures."""
    v_stribeck: float = 1.0e-2
    """Velocity scale over which friction falls from static to Coulomb, m/s."""
    F_round: float = 0.05
    """Width over which the stick-slip friction clamp is rounded, N (smooth for Newton/IPOPT)."""
    tau_stick: float = 2.0e-4
    """Time constant with which sticking friction stops the piston, s."""
    k_stop: float = 5.0e6
    """End-stop contact stiffness at x = 0 and x = stroke, N/m."""
    c_stop: float = 5.0e7
    """End-stop contact damping per metre of penetration (Hunt-Crossley), N s/m^2."""

    def __post_init__(self) -> None:
        require_positive(
            self,
            "stroke", "area_A", "area_B", "area_rod", "volume_A0", "volume_B0", "P_atm",
            "P_supply", "mass_piston", "R", "T", "Cv", "area_exponent", "v_stribeck", "F_round",
            "tau_stick", "k_stop", "r_laminar",
        )
        require_non_negative(
            self, "mass_load", "F_load", "F_static", "F_coulomb", "beta", "u_overlap", "u_edge",
            "leak_fraction", "c_stop",
        )
        if not self.P_supply > self.P_atm:
            raise ParameterError(
                f"ActuatorParameters.P_supply = {self.P_supply!r} Pa: must be above "
                f"P_atm = {self.P_atm!r} Pa"
            )
        if not 0.0 < self.r_cr < 1.0:
            raise ParameterError(f"ActuatorParameters.r_cr = {self.r_cr!r}: must be in (0, 1)")
        if not 1.0 < self.kappa < 2.0:
            raise ParameterError(f"ActuatorParameters.kappa = {self.kappa!r}: must be in (1, 2)")
        if not self.r_cr < self.r_laminar < 1.0:
            raise ParameterError(
                f"ActuatorParameters.r_laminar = {self.r_laminar!r}: must be in (r_cr, 1)"
            )
        if self.area_B >= self.area_A:
            raise ParameterError(
                f"ActuatorParameters.area_B = {self.area_B!r} m^2: must be below area_A = "
                f"{self.area_A!r} m^2 (the rod takes its share)"
            )
        if self.F_coulomb > self.F_static:
            raise ParameterError(
                f"ActuatorParameters.F_coulomb = {self.F_coulomb!r} N: must not exceed "
                f"F_static = {self.F_static!r} N"
            )
        if not 0.0 <= self.u_overlap + abs(self.u_null) < 5.0:
            raise ParameterError(
                f"ActuatorParameters.u_overlap + |u_null| = {self.u_overlap + abs(self.u_null)!r} V:"
                " must be below 5 V"
            )
        for name, volume, area in (
            ("volume_A0", self.volume_A0, self.area_A),
            ("volume_B0", self.volume_B0, self.area_B),
        ):
            if volume <= area * self.stroke / 2.0:
                raise ParameterError(
                    f"ActuatorParameters.{name} = {volume!r} m^3: must exceed the half-stroke "
                    f"swept volume {area * self.stroke / 2.0:.6g} m^3 (dead volume must be > 0)"
                )

    @property
    def mass(self) -> float:
        """Total moving mass M = M_p + M_L, kg."""
        return self.mass_piston + self.mass_load

    @property
    def dead_volume_A(self) -> float:
        """Chamber A volume at x = 0 (fully retracted), m^3."""
        return self.volume_A0 - self.area_A * self.stroke / 2.0

    @property
    def dead_volume_B(self) -> float:
        """Chamber B volume at x = stroke (fully extended), m^3."""
        return self.volume_B0 - self.area_B * self.stroke / 2.0

    @property
    def area_max(self) -> float:
        """Fully open orifice area pi/4 (5 C_v)^2, m^2."""
        return math.pi / 4.0 * (5.0 * self.Cv) ** 2

    def symbolic(self, free: Sequence[str] = ()) -> tuple[SimpleNamespace, ca.SX]:
        """The parameters as a namespace with the ``free`` ones replaced by SX symbols.

        Returns
        -------
        (namespace, theta)
            ``namespace`` has every field (and ``mass``) as an attribute, numbers for the
            fixed ones and SX for the free ones; ``theta`` is the SX column of the free
            parameters in the order given. ``mass`` may itself be named free (it then
            replaces ``mass_piston + mass_load``).
        """
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        values["mass"] = self.mass
        unknown = [name for name in free if name not in values]
        if unknown:
            raise ParameterError(
                f"free parameters {unknown} are not ActuatorParameters fields; allowed: "
                f"{sorted(values)}"
            )
        symbols = [ca.SX.sym(name) for name in free]
        values.update(zip(free, symbols))
        return SimpleNamespace(**values), ca.vertcat(*symbols) if symbols else ca.SX(0, 1)


@dataclass(frozen=True)
class LinearParameters:
    """The simplified linear model's physical parameters, Table B.2."""

    area: float = 3.1172e-3
    """A, piston effective area (rodless approximation A = A_A = A_B), m^2."""
    volume_total: float = 3.7251e-3
    """V_T, total volume of chambers A and B, m^3."""
    P_supply: float = 700000.0
    """P_s, supply pressure, Pa."""
    mass: float = 20.0
    """M, total moving mass, kg."""
    beta: float = 350.0
    """beta, viscous friction coefficient (= damping coefficient c), N s/m."""
    kappa: float = 1.4
    """kappa, specific heat ratio of air."""
    Kv: float = 0.65
    """K_v, velocity gain of (5.25), m/(V s)."""
    V_hi: float = 0.59
    """Upper valve offset of the friction function (fig. 5.10), V."""
    V_low: float = 0.78
    """Lower valve offset of the friction function (fig. 5.10), V."""

    def __post_init__(self) -> None:
        require_positive(self, "area", "volume_total", "P_supply", "mass", "Kv")
        require_non_negative(self, "beta", "V_hi", "V_low")
        if not 1.0 < self.kappa < 2.0:
            raise ParameterError(f"LinearParameters.kappa = {self.kappa!r}: must be in (1, 2)")
        require_at_most(self, 5.0, "V_hi", "V_low", strict=True, unit="V")


@dataclass(frozen=True)
class ControlParameters:
    """One cylinder's SLMC and friction-function values (Table 7.1, chapter 6)."""

    phi: float = 250.0
    """Boundary layer of the sliding surface, m/s^2 (the thesis's unitless 250)."""
    V_hi: float = 0.59
    """Upper valve offset, V."""
    V_low: float = 0.78
    """Lower valve offset, V."""
    V: float = 5.0
    """Switching gain of the SLMC, V."""

    def __post_init__(self) -> None:
        require_positive(self, "phi", "V")
        require_non_negative(self, "V_hi", "V_low")
        require_at_most(self, 5.0, "V_hi", "V_low", "V", unit="V")


@dataclass(frozen=True)
class PlatformGeometry:
    """Platform orientation model geometry, Table B.3."""

    L1: float = 0.644
    """Platform length 1, m."""
    L2: float = 0.8
    """Platform length 2, m."""
    L3: float = 1.1259
    """Platform length 3, m."""
    L4: float = 1.268
    """Platform length 4, m."""
    p0: float = 1.4985
    """Linear pneumatic actuator offset length (length at zero stroke), m."""
    h0: float = 1.49233
    """Platform centre point offset height, m."""

    def __post_init__(self) -> None:
        require_positive(self, "L1", "L2", "L3", "L4", "p0", "h0")


@dataclass(frozen=True)
class SupplyParameters:
    """The air supply line shared by the three valves (thesis 7.2 and 9.2).

    A source at ``P_source`` feeds, through a line restriction of effective area
    ``line_area``, a node of volume ``line_volume + reservoir_volume`` from which the
    three valves draw; the pressure each valve sees is the node pressure.
    """

    P_source: float = 700000.0
    """Pressure of the departmental supply behind the line, Pa (absolute)."""
    line_area: float = 4.0e-5
    """Effective orifice area of the supply line and its fittings, m^2."""
    line_volume: float = 8.0e-4
    """Air volume of the supply line between restriction and valves (10 m of 10 mm hose), m^3."""
    reservoir_volume: float = 0.0
    """Volume of an optional local reservoir at the valves (0: none), m^3."""

    def __post_init__(self) -> None:
        require_positive(self, "P_source", "line_area", "line_volume")
        require_non_negative(self, "reservoir_volume")


def _default_cylinders() -> tuple[ControlParameters, ...]:
    """Table 7.1: boundary layer and offsets of cylinders 1, 2 and 3."""
    return (
        ControlParameters(phi=250.0, V_hi=0.74, V_low=0.58),
        ControlParameters(phi=320.0, V_hi=0.5, V_low=0.55),
        ControlParameters(phi=200.0, V_hi=0.55, V_low=0.78),
    )


@dataclass(frozen=True)
class Parameters:
    """A whole parameter set: actuator, linear model, control, geometry and supply."""

    actuator: ActuatorParameters = field(default_factory=ActuatorParameters)
    linear: LinearParameters = field(default_factory=LinearParameters)
    control: ControlParameters = field(default_factory=ControlParameters)
    """The single-actuator controller of chapter 6 (phi 250, Table B.2 offsets)."""
    cylinders: tuple[ControlParameters, ...] = field(default_factory=_default_cylinders)
    """Per-cylinder values of Table 7.1, cylinders 1, 2, 3."""
    geometry: PlatformGeometry = field(default_factory=PlatformGeometry)
    supply: SupplyParameters = field(default_factory=SupplyParameters)
    name: str = "custom"
    """Where the set came from (preset name, or the identification that wrote it)."""

    def __post_init__(self) -> None:
        if len(self.cylinders) != 3:
            raise ParameterError(
                f"Parameters.cylinders has {len(self.cylinders)} entries: must have 3 (Table 7.1)"
            )


#: Valve dead band that reconciles (5.2) with K_v and the offsets (see msplab.models.valve).
THESIS_VALVE_OVERLAP = 0.74
THESIS_VALVE_NULL = -0.0865
THESIS_VALVE_EDGE = 0.1
THESIS_VALVE_CV = 1.449e-3

_PRESETS = {
    "thesis": lambda: Parameters(
        actuator=ActuatorParameters(
            Cv=THESIS_VALVE_CV,
            u_overlap=THESIS_VALVE_OVERLAP,
            u_null=THESIS_VALVE_NULL,
            u_edge=THESIS_VALVE_EDGE,
        ),
        name="thesis",
    ),
    "thesis-literal-valve": lambda: Parameters(
        actuator=ActuatorParameters(area_exponent=2.0, u_overlap=0.0, u_null=0.0),
        name="thesis-literal-valve",
    ),
}


def _mismatched() -> Parameters:
    """The thesis preset's plant off from its design values by the amounts the identification
    tests use: moving mass +30 %, static, Coulomb and viscous friction x1.5, a 6 bar supply
    (the valves' supply and the line's source). Its ``linear`` and ``control`` sections are
    the thesis's, so a controller designed on it is designed on the thesis's numbers."""
    base = _PRESETS["thesis"]()
    a = base.actuator
    actuator = dataclasses.replace(
        a, mass_piston=1.3 * a.mass_piston, F_static=1.5 * a.F_static, F_coulomb=1.5 * a.F_coulomb,
        beta=1.5 * a.beta, P_supply=600000.0,
    )
    supply = dataclasses.replace(base.supply, P_source=600000.0)
    return dataclasses.replace(base, actuator=actuator, supply=supply, name="mismatched")


_PRESETS["mismatched"] = _mismatched


def preset_names() -> list[str]:
    """Names accepted by :func:`preset`."""
    return sorted(_PRESETS)


def preset(name: str = "thesis") -> Parameters:
    """A named parameter set (see the module docstring)."""
    try:
        return _PRESETS[name]()
    except KeyError:
        raise ParameterError(
            f"unknown parameter preset {name!r}; allowed: {', '.join(preset_names())}"
        ) from None


def _to_plain(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj):
        return {f.name: _to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple):
        return [_to_plain(item) for item in obj]
    return obj


def _build(cls: type, data: Mapping[str, Any], where: str) -> Any:
    if not isinstance(data, Mapping):
        raise ParameterError(f"{where}: expected an object of {cls.__name__} fields, got {data!r}")
    known = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ParameterError(f"{where}: unknown fields {unknown}; allowed: {sorted(known)}")
    nested = {
        "actuator": ActuatorParameters,
        "linear": LinearParameters,
        "control": ControlParameters,
        "geometry": PlatformGeometry,
        "supply": SupplyParameters,
    }
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        if cls is Parameters and key in nested:
            kwargs[key] = _build(nested[key], value, f"{where}.{key}")
        elif cls is Parameters and key == "cylinders":
            kwargs[key] = tuple(
                _build(ControlParameters, item, f"{where}.cylinders[{i}]") for i, item in enumerate(value)
            )
        else:
            kwargs[key] = value
    try:
        return cls(**kwargs)
    except ParameterError as err:
        raise ParameterError(f"{where}: {err}") from None


def to_dict(params: Parameters) -> dict[str, Any]:
    """Plain-JSON form of a parameter set."""
    return _to_plain(params)


def from_dict(data: Mapping[str, Any], where: str = "parameters") -> Parameters:
    """Inverse of :func:`to_dict`; missing fields take the defaults, unknown ones are errors."""
    return _build(Parameters, data, where)


def save_json(params: Parameters, path: str | Path) -> None:
    """Write a parameter set as JSON."""
    Path(path).write_text(json.dumps(to_dict(params), indent=2) + "\n")


def load_json(path: str | Path) -> Parameters:
    """Read a parameter set written by :func:`save_json` (errors name the file and field)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ParameterError(f"{path}: not JSON ({err})") from None
    return from_dict(data, where=str(path))


def resolve(params: Parameters | str | None) -> Parameters:
    """A parameter set from a set, a preset name, or None (the ``thesis`` preset)."""
    if params is None:
        return preset("thesis")
    if isinstance(params, str):
        return preset(params)
    if isinstance(params, Parameters):
        return params
    raise ParameterError(f"expected Parameters, a preset name or None, got {type(params).__name__}")
