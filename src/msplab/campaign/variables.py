"""What a campaign can vary: the plant's parameters under names a user guesses, in SI units.

Each :class:`Variable` changes the *plant* (the twin's parameter set or its options); the
controllers are always designed on the nominal set. Valve offsets can differ per cylinder
(Table 7.1's cylinders differed): on the platform, ``valve_null`` and ``valve_dead_band``
may be drawn once per cylinder; on one actuator the first cylinder's value is used.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Callable

from msplab.models.parameters import Parameters


class CampaignError(ValueError):
    """A campaign specification, a flag or a result file that cannot be used (names what, where, what is allowed)."""


def _actuator(**fields: Callable[[Any, float], float]) -> Callable[[Parameters, float], Parameters]:
    """An apply function that sets actuator ``fields`` to ``f(actuator, value)``."""

    def apply(params: Parameters, value: float) -> Parameters:
        a = params.actuator
        return replace(params, actuator=replace(a, **{name: f(a, value) for name, f in fields.items()}))

    return apply


def _supply_pressure(params: Parameters, value: float) -> Parameters:
    return replace(params, actuator=replace(params.actuator, P_supply=value),
                   supply=replace(params.supply, P_source=value))


def _friction_scale(params: Parameters, value: float) -> Parameters:
    a = params.actuator
    return replace(params, actuator=replace(
        a, F_static=value * a.F_static, F_coulomb=value * a.F_coulomb, beta=value * a.beta))


def _cylinder_valve(kind: str) -> Callable[[Parameters, float, int], Parameters]:
    """Move cylinder ``i``'s valve null (``kind="null"``) or dead band by ``value - nominal``.

    The platform twin derives each cylinder's valve from the actuator and Table 7.1's
    offsets (:func:`msplab.twin.cylinder_actuators`: ``u_null_i = u_null + (dV_hi - dV_low)/2``,
    ``u_overlap_i = u_overlap + (dV_hi + dV_low)/2``), so cylinder i's value moves its offsets.
    """

    def apply(params: Parameters, value: float, i: int) -> Parameters:
        base = params.actuator.u_null if kind == "null" else params.actuator.u_overlap
        delta = value - base
        cyl = params.cylinders[i]
        moved = replace(cyl, V_hi=cyl.V_hi + delta, V_low=cyl.V_low + (-delta if kind == "null" else delta))
        return replace(params, cylinders=tuple(moved if j == i else c for j, c in enumerate(params.cylinders)))

    return apply


@dataclass(frozen=True)
class Variable:
    """One quantity a campaign varies.

    Attributes
    ----------
    name : str
        What the campaign file and ``--vary`` take.
    unit : str
        Its unit (SI).
    description : str
        What it is and what it changes.
    apply : callable or None
        ``apply(params, value) -> Parameters`` for the plant, or None for a twin option.
    twin_option : str or None
        The :class:`msplab.twin.Twin` option it sets instead.
    per_cylinder : callable or None
        ``per_cylinder(params, value, i) -> Parameters`` where cylinder i may differ.
    low, high : float
        The physically allowed range (inclusive); values outside are errors.
    """

    name: str
    unit: str
    description: str
    apply: Callable[[Parameters, float], Parameters] | None = None
    twin_option: str | None = None
    per_cylinder: Callable[[Parameters, float, int], Parameters] | None = None
    low: float = 0.0
    high: float = float("inf")


VARIABLES: dict[str, Variable] = {v.name: v for v in (
    Variable("mass", "kg", "moving mass of the piston-rod assembly M_p (Table B.1: 20)",
             _actuator(mass_piston=lambda a, v: v), low=1e-3),
    Variable("load_mass", "kg", "external load mass M_L on every actuator (adds M_L g to the load)",
             _actuator(mass_load=lambda a, v: v)),
    Variable("load_force", "N", "external force F_L at M_L = 0 (Table B.1: 200, gravity on the rod)",
             _actuator(F_load=lambda a, v: v)),
    Variable("friction_scale", "-", "factor on static, Coulomb and viscous friction together (1: Table B.1)",
             _friction_scale),
    Variable("static_friction", "N", "static (breakaway) friction F_sf (Table B.1: 19)",
             _actuator(F_static=lambda a, v: v)),
    Variable("coulomb_friction", "N", "Coulomb (sliding) friction F_df (Table B.1: 2.4)",
             _actuator(F_coulomb=lambda a, v: v)),
    Variable("viscous_friction", "N s/m", "viscous friction coefficient beta (Table B.1: 350)",
             _actuator(beta=lambda a, v: v)),
    Variable("supply_pressure", "Pa", "absolute supply pressure P_s (and the shared line's source; 7e5)",
             _supply_pressure, low=1.5e5, high=1.2e6),
    Variable("valve_null", "V", "valve null offset u_null: the true closed point is 5 V + u_null (thesis preset -0.0865)",
             _actuator(u_null=lambda a, v: v), per_cylinder=_cylinder_valve("null"), low=-2.0, high=2.0),
    Variable("valve_dead_band", "V", "valve dead band half-width (spool overlap) u_overlap (thesis preset 0.74)",
             _actuator(u_overlap=lambda a, v: v), per_cylinder=_cylinder_valve("overlap"), low=0.0, high=3.0),
    Variable("valve_scale", "-", "factor on the valve constant C_v (flow per volt of opening)",
             _actuator(Cv=lambda a, v: v * a.Cv), low=1e-3),
    Variable("encoder_noise", "m", "standard deviation of the encoder noise before quantisation",
             twin_option="noise_std"),
    Variable("frame_loss", "-", "probability that a sample's encoder frame is lost (the controller keeps the last reading)",
             twin_option="frame_loss", high=0.999),
)}
"""Every variable a campaign can vary, by name."""


def get_variable(name: str, where: str = "") -> Variable:
    """The variable called ``name``; :class:`CampaignError` lists the allowed names."""
    try:
        return VARIABLES[name]
    except KeyError:
        raise CampaignError(
            f"{where}unknown parameter {name!r}; allowed: {', '.join(VARIABLES)} (see --list-parameters)"
        ) from None


def check_value(variable: Variable, value: float, where: str = "") -> None:
    """Raise :class:`CampaignError` if ``value`` lies outside the variable's allowed range."""
    if not variable.low <= value <= variable.high:
        raise CampaignError(
            f"{where}{variable.name} = {value!r} {variable.unit}: allowed [{variable.low:g}, {variable.high:g}]"
        )


def plant(nominal: Parameters, values: dict[str, float | tuple[float, ...]]) -> tuple[Parameters, dict[str, float]]:
    """The plant's parameter set and twin options for one case.

    Parameters
    ----------
    nominal : Parameters
        The controllers' design set.
    values : dict
        Variable name -> value (SI), or a tuple of three per-cylinder values.

    Returns
    -------
    (Parameters, dict)
        The plant's set (named ``"<nominal>+varied"``) and the twin options.
    """
    params, options = nominal, {}
    for name, value in values.items():
        var = get_variable(name)
        if isinstance(value, tuple):
            if var.per_cylinder is None:
                raise CampaignError(f"{name} cannot differ per cylinder; only "
                                    f"{', '.join(v.name for v in VARIABLES.values() if v.per_cylinder)} can")
            params = var.apply(params, value[0])  # the single actuator takes cylinder 1's value
            for i, v in enumerate(value):
                params = var.per_cylinder(params, v, i)
        elif var.twin_option is not None:
            options[var.twin_option] = float(value)
        else:
            params = var.apply(params, float(value))
    return replace(params, name=f"{nominal.name}+varied"), options
