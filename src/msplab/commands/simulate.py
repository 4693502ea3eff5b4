"""``msplab simulate``: open-loop experiments of chapter 5 on the digital twin."""

from __future__ import annotations

import argparse


from msplab import twin
from msplab.commands.common import (
    CliError,
    add_output_options,
    add_params_options,
    emit,
    finite,
    finite_positive,
    params_from_args,
    pyplot,
)
from msplab.identification import experiments, openloop


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``simulate step`` and ``simulate ramp``."""
    parser = subparsers.add_parser("simulate", help="open-loop runs of the digital twin")
    kinds = parser.add_subparsers(dest="kind", metavar="KIND")
    kinds.required = True

    step = kinds.add_parser("step", help="open-loop step of u (fig. 5.6) or of the valve voltage")
    group = step.add_mutually_exclusive_group()
    group.add_argument("--u", type=finite, default=0.5, help="control input step, V in [-5, 5] (default 0.5)")
    group.add_argument("--valve-step", type=finite, metavar="V", help="raw valve voltage, V in [0, 10]")
    step.add_argument("--duration", type=finite_positive, default=5.0, help="s (default 5)")
    add_params_options(step)
    add_output_options(step)
    step.set_defaults(func=_step)

    ramp = kinds.add_parser("ramp", help="slow valve ramp from 5 V (fig. 5.9)")
    ramp.add_argument("--rate", type=finite_positive, default=0.1, help="V/s (default 0.1)")
    ramp.add_argument("--direction", choices=("up", "down"), default="up")
    ramp.add_argument("--duration", type=finite_positive, default=20.0, help="s (default 20)")
    add_params_options(ramp)
    add_output_options(ramp)
    ramp.set_defaults(func=_ramp)


def _step(args: argparse.Namespace) -> int:
    params = params_from_args(args)
    control = params.control
    try:
        if args.valve_step is not None:
            experiment = experiments.valve_step(args.valve_step, args.duration, params.actuator.stroke)
        else:
            experiment = experiments.step(
                args.u, args.duration, control.V_hi, control.V_low, params.actuator.stroke
            )
    except ValueError as err:
        raise CliError(str(err)) from None
    result = twin.single(params).simulate(experiment.u_valve, experiment.x0)
    velocity = openloop.steady_velocity(result.t, result.y[:, 0], params.actuator.stroke)
    out = {
        "experiment": experiment.name,
        "params": params.name,
        "u_valve": float(experiment.u_valve[0]),
        "steady_velocity": velocity,
        "x_start": float(result.x[0, 0]),
        "x_end": float(result.x[-1, 0]),
    }
    if args.valve_step is None:
        out["u"] = args.u
        out["Kv"] = velocity / args.u if args.u else None
    text = f"{experiment.name}: u_valve = {out['u_valve']:.3f} V, steady velocity {velocity:.4f} m/s"
    if out.get("Kv") is not None:
        text += f", Kv = {out['Kv']:.3f} m/(V s) (thesis 0.65, (5.25))"
    emit(args, out, text)
    if args.plot:
        _plot(result, args.plot, experiment.name)
    return 0


def _ramp(args: argparse.Namespace) -> int:
    params = params_from_args(args)
    experiment = experiments.ramp(args.rate, args.direction, args.duration, params.actuator.stroke)
    result = twin.single(params).simulate(experiment.u_valve, experiment.x0)
    offset = openloop.ramp_offset(experiment.u_valve, result.y[1:, 0], args.direction)
    name = "V_hi" if args.direction == "up" else "V_low"
    out = {
        "experiment": experiment.name,
        "params": params.name,
        "offset": offset,
        name: offset,
        "threshold_velocity": openloop.OFFSET_VELOCITY,
    }
    thesis = {"V_hi": 0.59, "V_low": 0.78}[name]
    text = (
        f"{experiment.name}: mean velocity reaches {openloop.OFFSET_VELOCITY} m/s at "
        f"{name} = {offset:.3f} V (thesis Table B.2: {thesis} V)"
    )
    emit(args, out, text)
    if args.plot:
        _plot(result, args.plot, experiment.name, mean_velocity=True)
    return 0


def _plot(result: twin.TwinResult, path: str, title: str, mean_velocity: bool = False) -> None:
    plt = pyplot()
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 7))
    t = result.t
    axes[0].plot(t, result.x[:, 0], label="true")
    axes[0].plot(t, result.y[:, 0], ".", ms=1.5, label="encoder")
    axes[0].set_ylabel("position x (m)")
    axes[0].legend()
    axes[1].plot(t, result.xdot[:, 0], lw=0.8, label="true")
    if mean_velocity:
        axes[1].plot(t, openloop.mean_velocity(result.y[:, 0]), label="mean (0.5 s)")
        axes[1].axhline(openloop.OFFSET_VELOCITY, ls="--", c="k", lw=0.6)
        axes[1].axhline(-openloop.OFFSET_VELOCITY, ls="--", c="k", lw=0.6)
        axes[1].legend()
    axes[1].set_ylabel("velocity (m/s)")
    axes[2].step(t[:-1], result.u_valve[:, 0], where="post")
    axes[2].set_ylabel("u_valve (V)")
    axes[2].set_xlabel("time (s)")
    axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
