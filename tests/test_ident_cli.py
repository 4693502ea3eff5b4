"""``msplab experiment`` and ``msplab identify`` end to end."""

import json

from msplab.cli import main
from msplab.commands.identify import PRESET_PRIOR
from msplab.identification import fitting, nonlinear, pipeline
from msplab.models.parameters import preset, save_json


def test_experiment_and_identify_ramp(tmp_path, capsys):
    log = tmp_path / "ramps.csv"
    assert main(["experiment", "ramps", "--out", str(log), "--seed", "1"]) == 0
    capsys.readouterr()
    assert main(["identify", str(log), "--method", "ramp", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    # Thesis preset: offsets near Table B.2's 0.59 / 0.78 V.
    assert abs(out["V_hi"] - 0.59) < 0.05 and abs(out["V_low"] - 0.78) < 0.05
    assert "V_hi_std" in out and "fit_percent_validation" in out


def test_identify_linear_json_keys(tmp_path, capsys):
    log = tmp_path / "u.npz"
    assert main(["experiment", "random-u", "--duration", "12", "--out", str(log)]) == 0
    capsys.readouterr()
    assert main(["identify", str(log), "--method", "linear", "--json", "--plot", str(tmp_path / "f.png")]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("Kv", "V_hi", "V_low", "wn", "zeta", "beta"):
        assert key in out and f"{key}_std" in out
    assert out["fit_percent"] > 90.0
    assert (tmp_path / "f.png").stat().st_size > 0


def test_bad_log_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("time_s,u_valve_V,x_m\n0,5,0.6\n0.01,12,0.6\n")
    assert main(["identify", str(bad), "--method", "step"]) == 2
    assert "row 2 (line 3), column 'u_valve_V'" in capsys.readouterr().err


def test_no_nonlinear_only_with_auto(tmp_path, capsys):
    log = tmp_path / "ramps.csv"
    assert main(["experiment", "ramps", "--out", str(log), "--seed", "1"]) == 0
    capsys.readouterr()
    assert main(["identify", str(log), "--method", "ramp", "--no-nonlinear"]) == 2
    assert "--no-nonlinear: only with --method auto (got --method ramp)" in capsys.readouterr().err


def test_substeps_reach_the_nonlinear_fits(tmp_path, capsys, monkeypatch):
    # --substeps goes to the auto pipeline and to --method nonlinear (default 5, the twin's); not a
    # whole number >= 1 is refused by the parser.
    log = tmp_path / "ramps.csv"
    assert main(["experiment", "ramps", "--out", str(log), "--seed", "1"]) == 0
    seen = []
    result = pipeline.PipelineResult([fitting.FitReport("ramp", {"V_hi": 0.6}, {"V_hi": 0.01})], params=preset("thesis"))
    monkeypatch.setattr(pipeline, "identify", lambda *a, **k: seen.append(("auto", k["substeps"])) or result)
    monkeypatch.setattr(nonlinear, "fit_nonlinear", lambda *a, **k: seen.append(("nonlinear", k["substeps"])) or result.stages[0])
    for method, args in (("auto", ["--substeps", "2"]), ("auto", []), ("nonlinear", ["--substeps", "3"])):
        main(["identify", str(log), "--method", method, *args])
    assert seen == [("auto", 2), ("auto", 5), ("nonlinear", 3)]
    capsys.readouterr()
    for bad, why in (("0", "'0': must be >= 1"), ("1.5", "'1.5' is not an integer")):
        try:
            code = main(["identify", str(log), "--method", "auto", "--substeps", bad])
        except SystemExit as exit_:
            code = exit_.code
        assert code == 2 and f"argument --substeps: {why}" in capsys.readouterr().err


def test_nonlinear_fit_on_a_preset_prior_says_so(tmp_path, capsys, monkeypatch):
    # The nonlinear fit holds areas, volumes, masses and load fixed; taken from a preset rather
    # than the rig's own file, the report says so (measured: the LuGre rig of the tests fitted on
    # the thesis preset is "identified" with its supply 7.1 bar against 5). Not with --params-file,
    # nor when no nonlinear fit ran.
    log, own = tmp_path / "ramps.csv", tmp_path / "rig.json"
    assert main(["experiment", "ramps", "--out", str(log), "--seed", "1"]) == 0
    save_json(preset("thesis"), own)
    stages = {"nl": [fitting.FitReport("nonlinear", {"Cv": 1e-3}, {"Cv": 1e-5})],
              "lin": [fitting.FitReport("linear", {"Kv": 0.6}, {"Kv": 0.01})]}
    kind = []
    monkeypatch.setattr(pipeline, "identify", lambda *a, **k: pipeline.PipelineResult(stages[kind[-1]], params=preset("thesis")))
    monkeypatch.setattr(nonlinear, "fit_nonlinear", lambda *a, **k: stages["nl"][0])
    warning = PRESET_PRIOR.format(name="thesis")
    for method, which, extra, expected in (("auto", "nl", [], True), ("auto", "nl", ["--params-file", str(own)], False),
                                           ("auto", "lin", [], False), ("nonlinear", "nl", [], True)):
        kind.append(which)
        capsys.readouterr()
        main(["identify", str(log), "--method", method, *extra])
        assert (f"warning: {warning}" in capsys.readouterr().out) is expected
        main(["identify", str(log), "--method", method, "--json", *extra])
        assert (warning in json.loads(capsys.readouterr().out).get("warnings", [])) is expected
