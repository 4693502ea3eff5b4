"""The ``msplab model`` and ``msplab simulate`` commands: JSON figures and exit codes."""

import json
import subprocess
import sys

import pytest

from msplab.cli import main


def run_json(capsys, *argv):
    assert main([*argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_model_linear_json(capsys):
    out = run_json(capsys, "model", "linear")
    assert out["k"] == pytest.approx(10225.3, abs=0.1)  # (5.20) with Table B.2
    assert out["wn"] == pytest.approx(22.61, abs=0.005)  # Table B.2
    assert out["zeta"] == pytest.approx(0.387, abs=0.0005)  # Table B.2
    assert out["Kv"] == 0.65
    assert sorted(p[1] for p in out["poles"])[1] == pytest.approx(0.0, abs=1e-9)


def test_simulate_step_and_ramp_json(capsys, tmp_path):
    out = run_json(capsys, "simulate", "step", "--u", "0.5", "--duration", "5")
    assert out["steady_velocity"] == pytest.approx(0.325, rel=0.03)  # (5.25)
    plot = tmp_path / "ramp.png"
    out = run_json(capsys, "simulate", "ramp", "--rate", "0.1", "--direction", "down", "--duration", "12", "--plot", str(plot))
    assert out["V_low"] == pytest.approx(0.78, abs=0.02)  # Table B.2
    assert plot.stat().st_size > 10_000
    out = run_json(capsys, "simulate", "step", "--valve-step", "3.5", "--duration", "4")
    assert out["steady_velocity"] < 0


@pytest.mark.parametrize(
    "argv, words",
    [
        (["simulate", "step", "--u", "7"], "[-5, 5]"),
        (["simulate", "step", "--duration", "-1"], "must be > 0"),
        (["simulate", "step", "--valve-step", "12"], "[0, 10]"),
        (["simulate", "ramp", "--direction", "sideways"], "invalid choice"),
        (["model", "linear", "--params", "nope"], "invalid choice"),
        (["model", "linear", "--params-file", "/nonexistent.json"], "nonexistent"),
    ],
)
def test_bad_input_exits_2_with_a_message(capsys, argv, words):
    assert main(argv) == 2
    assert words in capsys.readouterr().err


def test_bad_parameter_file_names_the_field(capsys, tmp_path):
    path = tmp_path / "p.json"
    path.write_text(json.dumps({"actuator": {"r_cr": 2.0}}))
    assert main(["model", "linear", "--params-file", str(path)]) == 2
    err = capsys.readouterr().err
    assert "p.json" in err and "r_cr" in err and "(0, 1)" in err


def test_console_script_exit_code():
    proc = subprocess.run(
        [sys.executable, "-m", "msplab.cli", "simulate", "step", "--u", "9"], capture_output=True, text=True
    )
    assert proc.returncode == 2 and "control input" in proc.stderr


def test_json_output_is_strict_json(capsys):
    # RFC 8259 has no NaN or Infinity: a figure that is not a number (an error of a parameter the
    # log does not inform, a variance of inf) is written as null, and the output parses strictly.
    import argparse

    import numpy as np

    from msplab.commands.common import emit

    def refuse(name):
        raise ValueError(f"not JSON: {name}")

    emit(argparse.Namespace(json=True), {"a": float("nan"), "b": [np.float64("inf"), 1.5], "c": {"d": -np.inf, "e": np.arange(2)}}, "")
    out = json.loads(capsys.readouterr().out, parse_constant=refuse)
    assert out == {"a": None, "b": [None, 1.5], "c": {"d": None, "e": [0, 1]}}
