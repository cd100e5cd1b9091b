"""Problem files: every kind of bad input gives exit status 2 and a message naming the file,
the key path and the value; valid files round-trip."""

import textwrap

import numpy as np
import pytest
import yaml

from hexopt.cli import main
from hexopt.errors import ProblemError
from hexopt.params import Params
from hexopt.app.problem import Problem, load_problem
from hexopt.model.laws import APPENDIX_SLOPES

FULL_DEFAULTS = """
name: protocol4
description: "free text"
model:
  mass_kg: 0.0025
  inertia_kg_m2: 2.04e-7
  stiffness_N_per_m: 1.0
  feet_body_m: [[-0.011, 0.020], [0.013, 0.007], [-0.013, -0.010]]
  force_amplitudes_N: [[0.0051, -0.0049], [-0.0051, -0.0040], [0.0032, 0.0049]]
  force_harmonics: [[1, 1], [1, 2], [1, 1]]
  joints_body_m: [[-0.004, 0.008], [0.004, 0.002], [-0.004, -0.004]]
  posture: sprawled
  feet_convention: physical
protocol:
  speeds: [0.25]
  frequency: 10.0
  touchdown: nominal
  d_shift_m: [0, 0, 0]
  l_follows_shift: true
solver: {intervals: 40, formulation: symmetric, tol: 1.0e-10, max_iter: 200}
analysis: {verify: true, bifurcations: true, circling: true, continuation: natural, region: null}
design:
  objective: none
  feet_lower_m: null
  feet_upper_m: null
  frequency_bounds_hz: null
  target_speed_mps: null
  min_margin: null
simulate: {strides: 10, perturbation: null}
output: {figures: true}
"""

FEET = "[[-0.011, 0.020], [0.013, 0.007], [-0.013, -0.010]]"


@pytest.fixture
def validate(tmp_path, capsys):
    """Write YAML text to a file, run ``hexopt validate`` on it: (status, stderr, path)."""
    def run(text, *extra, name="case.yaml"):
        path = tmp_path / name
        path.write_text(textwrap.dedent(text))
        status = main(["validate", str(path), *extra])
        err = capsys.readouterr().err
        return status, err, path
    return run


def assert_bad(result, *expected):
    status, err, path = result
    assert status == 2
    assert str(path) in err
    assert "Traceback" not in err
    for text in expected:
        assert text in err, f"{text!r} not in message:\n{err}"


# --- files that cannot be read -----------------------------------------------------------
def test_missing_file(tmp_path, capsys):
    path = tmp_path / "nope.yaml"
    assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "no such problem file" in err


def test_not_yaml(validate):
    assert_bad(validate("model: [1, 2\n"), "not valid YAML", "line 1")


def test_not_a_mapping(validate):
    assert_bad(validate("- 1\n- 2\n"), "top level must be a mapping", "list")


def test_duplicate_key(validate):
    assert_bad(validate("model: {}\nmodel: {}\n"), "duplicate key 'model'")


# --- unknown keys at every level ---------------------------------------------------------
@pytest.mark.parametrize("text, path", [
    ("modle: {}", "modle"),
    ("model: {mass: 1}", "model.mass"),
    ("protocol: {speed: [0.2]}", "protocol.speed"),
    ("protocol: {speeds: {start: 0.1, stop: 0.2, num: 2, step: 1}}", "protocol.speeds.step"),
    ("protocol: {frequency: {law: line, slope: 3}}", "protocol.frequency.slope"),
    ("protocol: {frequency: {protocol: 2, cap: 1}}", "protocol.frequency.cap"),
    ("protocol: {touchdown: {law: appendix, bp: 0.3}}", "protocol.touchdown.bp"),
    ("solver: {iterations: 3}", "solver.iterations"),
    ("analysis: {regions: null}", "analysis.regions"),
    ("analysis: {region: {speeds_mps: {start: 0.1, stop: 0.2, num: 2}, "
     "frequencies_hz: {start: 5, stop: 10, num: 3}, foo: 1}}", "analysis.region.foo"),
    ("design: {objectives: none}", "design.objectives"),
    ("simulate: {perturbation: {stride: 1, variable: theta, factor: 2, size: 1}}",
     "simulate.perturbation.size"),
    ("output: {plots: true}", "output.plots"),
])
def test_unknown_key(validate, text, path):
    assert_bad(validate(text), f"unknown key {path}", "allowed keys")


def test_unknown_key_suggests(validate):
    assert_bad(validate("model: {mass: 1}"), "did you mean 'mass_kg'?")


# --- wrong types -------------------------------------------------------------------------
@pytest.mark.parametrize("text, path, value", [
    ("model: {mass_kg: heavy}", "model.mass_kg", "'heavy'"),
    ("model: {mass_kg: '0.0025'}", "model.mass_kg", "'0.0025'"),
    ("model: {mass_kg: true}", "model.mass_kg", "True"),
    ("solver: {intervals: 4.5}", "solver.intervals", "4.5"),
    ("analysis: {verify: 3}", "analysis.verify", "3"),
    ("model: {feet_body_m: [[1, 2], [3, 4]]}", "model.feet_body_m", "[[1, 2], [3, 4]]"),
    ("model: {force_harmonics: [[1, 1.5], [1, 2], [1, 1]]}", "model.force_harmonics[0][1]", "1.5"),
    ("protocol: {speeds: fast}", "protocol.speeds", "'fast'"),
    ("protocol: {frequency: [10]}", "protocol.frequency", "[10]"),
    ("name: 'a b'", "name", "'a b'"),
])
def test_wrong_type(validate, text, path, value):
    assert_bad(validate(text), f"{path} = {value}")


# --- NaN and infinity --------------------------------------------------------------------
@pytest.mark.parametrize("text, path, value", [
    ("model: {mass_kg: .nan}", "model.mass_kg", "nan"),
    ("model: {feet_body_m: [[-0.011, .inf], [0.013, 0.007], [-0.013, -0.010]]}",
     "model.feet_body_m[0][1]", "inf"),
    ("protocol: {speeds: [0.1, .inf]}", "protocol.speeds[1]", "inf"),
    ("protocol: {frequency: .nan}", "protocol.frequency", "nan"),
    ("protocol: {d_shift_m: [0, -.inf, 0]}", "protocol.d_shift_m[1]", "-inf"),
    ("solver: {tol: .NaN}", "solver.tol", "nan"),
    ("simulate: {perturbation: {stride: 1, variable: theta, factor: .inf}}",
     "simulate.perturbation.factor", "inf"),
])
def test_not_finite(validate, text, path, value):
    assert_bad(validate(text), f"{path} = {value}", "finite")


# --- non-positive physical constants and frequencies --------------------------------------
@pytest.mark.parametrize("text, path, value", [
    ("model: {mass_kg: 0}", "model.mass_kg", "0"),
    ("model: {mass_kg: -0.0025}", "model.mass_kg", "-0.0025"),
    ("model: {inertia_kg_m2: -2.0e-7}", "model.inertia_kg_m2", "-2e-07"),
    ("model: {stiffness_N_per_m: 0}", "model.stiffness_N_per_m", "0"),
    ("protocol: {frequency: 0}", "protocol.frequency", "0"),
    ("protocol: {frequency: -10}", "protocol.frequency", "-10"),
    ("protocol: {frequency: {law: constant, f_hz: -2}}", "protocol.frequency.f_hz", "-2"),
    ("protocol: {frequency: {law: table, speeds_mps: [0.1, 0.2], f_hz: [10, 0]}}",
     "protocol.frequency.f_hz[1]", "0.0"),
])
def test_not_positive(validate, text, path, value):
    assert_bad(validate(text), f"{path} = {value}", "greater than 0" if "table" not in text else "> 0")


def test_line_frequency_negative_inside_speed_range(validate):
    text = ("protocol: {speeds: {start: 0.1, stop: 0.6, num: 6}, "
            "frequency: {law: line, slope_hz_per_mps: -30}}")
    assert_bad(validate(text), "protocol.frequency = {'law': 'line'", "V_des = 0.6")


def test_line_frequency_positive_on_speed_range_is_valid(validate):
    # f < 0 far outside the requested speeds does not matter.
    status, err, _ = validate("protocol: {speeds: [0.2, 0.3], "
                              "frequency: {law: line, slope_hz_per_mps: -30}}")
    assert status == 0, err


# --- speed lists -------------------------------------------------------------------------
@pytest.mark.parametrize("text, path, value, why", [
    ("protocol: {speeds: []}", "protocol.speeds", "[]", "at least one speed"),
    ("protocol: {speeds: [0.3, 0.2]}", "protocol.speeds", "[0.3, 0.2]", "strictly increasing"),
    ("protocol: {speeds: [0.2, 0.2]}", "protocol.speeds", "[0.2, 0.2]", "without repeats"),
    ("protocol: {speeds: [0, 0.2]}", "protocol.speeds", "[0, 0.2]", "> 0 m/s"),
    ("protocol: {speeds: {start: 0.1, stop: 0.6, num: 0}}", "protocol.speeds.num", "0",
     "greater than or equal to 1"),
    ("protocol: {speeds: {start: 0.6, stop: 0.1, num: 5}}", "protocol.speeds.stop", "0.1",
     "stop >= start"),
    ("protocol: {speeds: {start: 0.2, stop: 0.2, num: 5}}", "protocol.speeds.stop", "0.2",
     "repeat"),
    ("protocol: {speeds: {start: 0.1, num: 5}}", "protocol.speeds.stop", "", "missing"),
])
def test_bad_speeds(validate, text, path, value, why):
    assert_bad(validate(text), f"{path} = {value}" if value else path, why)


# --- feet ----------------------------------------------------------------------------------
def test_foot_on_body_axis(validate):
    text = "model: {feet_body_m: [[0, 0.020], [0.013, 0.007], [-0.013, -0.010]]}"
    assert_bad(validate(text), "model.feet_body_m[0] = [0.0, 0.02]", "e1 != 0", "zero leg length")


def test_foot_at_com(validate):
    text = "model: {feet_body_m: [[-0.011, 0.020], [5.0e-5, 5.0e-5], [-0.013, -0.010]]}"
    assert_bad(validate(text), "model.feet_body_m[1] = [5e-05, 5e-05]", "leg 2", "zero length")


# --- force pattern without a periodic design path ------------------------------------------
def test_fore_aft_impulse_does_not_cancel(validate):
    text = "model: {force_amplitudes_N: [[0.0051, -0.0049], [-0.0051, -0.0040], [0.0032, 0.0060]]}"
    assert_bad(validate(text), "model.force_amplitudes_N = [[0.0051, -0.0049]",
               "no periodic forward speed")


def test_parameter_error_names_the_yaml_key(validate):
    text = "model: {force_amplitudes_N: [[0, -0.0049], [-0.0051, -0.0040], [0.0032, 0.0049]]}"
    assert_bad(validate(text), "model.force_amplitudes_N[0].x = 0.0", "nonzero")


# --- bounds, objective, touchdown ----------------------------------------------------------
def test_feet_bounds_lower_above_upper(validate):
    text = ("design: {feet_lower_m: [[-0.02, 0.01], [0.02, 0.0], [-0.02, -0.02]],\n"
            "         feet_upper_m: [[0.0, 0.03], [0.01, 0.01], [-0.01, 0.0]]}")
    assert_bad(validate(text), "design.feet_lower_m[1][0] = 0.02", "feet_upper_m[1][0] = 0.01")


def test_feet_bounds_need_both(validate):
    assert_bad(validate(f"design: {{feet_lower_m: {FEET}}}"), "design.feet_upper_m", "together")


def test_frequency_bounds_lower_above_upper(validate):
    assert_bad(validate("design: {frequency_bounds_hz: [12, 8]}"),
               "design.frequency_bounds_hz = [12.0, 8.0]", "lo <= hi")


def test_unknown_objective(validate):
    assert_bad(validate("design: {objective: fastest}"), "design.objective = 'fastest'",
               "'min_moment'", "'max_margin'")


@pytest.mark.parametrize("text, path", [
    ("protocol: {touchdown: sideways}", "protocol.touchdown"),
    ("protocol: {touchdown: {law: sideways}}", "protocol.touchdown.law"),
    ("analysis: {region: {speeds_mps: {start: 0.1, stop: 0.2, num: 2}, "
     "frequencies_hz: {start: 5, stop: 10, num: 3}, touchdown: [sideways]}}",
     "analysis.region.touchdown[0]"),
])
def test_unknown_touchdown_law(validate, text, path):
    assert_bad(validate(text), f"{path} = 'sideways'", "'appendix'", "'outward'")


def test_unknown_frequency_law(validate):
    assert_bad(validate("protocol: {frequency: {law: cubic}}"),
               "protocol.frequency = {'law': 'cubic'}", "{protocol: 1|2|3|4}")


def test_perturbation_after_last_stride(validate):
    text = "simulate: {strides: 3, perturbation: {stride: 3, variable: theta, factor: 2}}"
    assert_bad(validate(text), "simulate.perturbation.stride = 3", "< simulate.strides = 3")


def test_error_count_and_description(validate):
    status, err, _ = validate("model: {mass_kg: -1, inertia_kg_m2: -1}")
    assert status == 2
    assert "1 more error" in err
    assert "Body mass m [kg]" in err  # the field's documentation: unit and default


# --- valid files -----------------------------------------------------------------------
def test_defaults_round_trip(tmp_path):
    full = tmp_path / "protocol4.yaml"
    full.write_text(FULL_DEFAULTS)
    empty = tmp_path / "protocol4_empty.yaml"
    empty.write_text("name: protocol4\ndescription: free text\n")
    problem = load_problem(full)
    assert problem == load_problem(empty)
    assert problem.source == full
    assert problem.params() == Params()
    np.testing.assert_array_equal(problem.speeds(), [0.25])
    assert problem.frequency_law()(0.4) == 10.0
    (design,) = problem.designs()
    assert (design.V_des, design.f_hz, design.feet) == (0.25, 10.0, Params().feet)
    again = tmp_path / "again.yaml"
    again.write_text(yaml.safe_dump(problem.to_dict()))
    assert load_problem(again) == problem


def test_name_defaults_to_stem(tmp_path):
    path = tmp_path / "my-study.yaml"
    path.write_text("")
    problem = load_problem(path)
    assert problem.name == "my-study"
    assert str(problem.default_out_dir()) == "results/my-study"


def test_yaml_exponent_without_dot_is_a_float(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("solver: {tol: 1e-12}\n")
    assert load_problem(path).solver.tol == 1e-12


def test_designs_follow_protocol_iv(tmp_path):
    path = tmp_path / "p4.yaml"
    path.write_text("protocol: {speeds: [0.2, 0.35, 0.45], frequency: {protocol: 4}, "
                    "touchdown: appendix, d_shift_m: [0.001, 0, -0.001]}\n")
    designs = load_problem(path).designs()
    np.testing.assert_allclose([d.f_hz for d in designs], [8.5, 13.0, 13.0])
    assert designs[0].feet == Params().feet
    moved = np.array(Params().feet) + 0.2 * np.array(APPENDIX_SLOPES)
    np.testing.assert_allclose(designs[2].feet, moved)
    assert designs[1].d_shift == (0.001, 0.0, -0.001)


def test_upright_posture(tmp_path):
    path = tmp_path / "u.yaml"
    path.write_text("model: {posture: upright}\n")
    assert load_problem(path).params() == Params.upright()


def test_speed_grid(tmp_path):
    path = tmp_path / "g.yaml"
    path.write_text("protocol: {speeds: {start: 0.10, stop: 0.60, num: 51}}\n")
    np.testing.assert_allclose(load_problem(path).speeds(), np.linspace(0.1, 0.6, 51))


def test_shipped_problem_files_are_valid(capsys):
    from pathlib import Path
    from hexopt.app.problem import is_scan_file
    files = [f for f in sorted((Path(__file__).parents[1] / "problems").glob("*.yaml"))
             if not is_scan_file(f)]  # scan files: tests/test_scan.py
    assert len(files) >= 6
    for path in files:
        assert main(["validate", str(path), "-q"]) == 0, capsys.readouterr().err
        assert load_problem(path).name == path.stem


# --- --set overrides -----------------------------------------------------------------------
def test_set_override_applies(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("protocol: {speeds: [0.25]}\n")
    problem = load_problem(path, ["protocol.speeds=[0.2,0.3]", "solver.intervals=60",
                                  "protocol.frequency={protocol: 2}"])
    np.testing.assert_array_equal(problem.speeds(), [0.2, 0.3])
    assert problem.solver.intervals == 60
    assert problem.frequency_law()(0.35) == pytest.approx(13.0)


@pytest.mark.parametrize("override, expected", [
    ("protocol.speeds=[0.3,0.2]", "(with --set protocol.speeds=[0.3,0.2]): protocol.speeds = [0.3, 0.2]"),
    ("model.mass_kg=-1", "(with --set model.mass_kg=-1): model.mass_kg = -1"),
    ("model.mas_kg=1", "unknown key model.mas_kg"),
    ("solver.tol=.nan", "solver.tol = nan"),
    ("solver", "expected KEY=VALUE"),
    ("protocol.speeds=[0.2", "not valid YAML"),
    ("protocol.speeds.start=0.1", "protocol.speeds = [0.25] is not a mapping"),
])
def test_set_override_is_validated(validate, override, expected):
    assert_bad(validate("protocol: {speeds: [0.25]}", "--set", override), expected)


def test_load_problem_raises_problem_error(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("model: {mass_kg: 0}\n")
    with pytest.raises(ProblemError, match=r"model\.mass_kg = 0"):
        load_problem(path)
    with pytest.raises(ValueError):  # ProblemError is a ValueError too
        load_problem(path)


def test_problem_is_frozen():
    problem = Problem()
    with pytest.raises(Exception):
        problem.solver.intervals = 3


@pytest.mark.parametrize("file_name, name", [("my problem.yaml", "my_problem"),
                                             ("été 2 (copy).yaml", "t_2_copy"),
                                             ("-odd-.yaml", "odd")])
def test_a_file_without_a_name_gets_a_valid_one_from_its_file_name(tmp_path, file_name, name):
    """Issue 14: ``my problem.yaml`` without ``name:`` was rejected over the key ``name``,
    which the user never wrote.  The derived name passes the name pattern and is the
    stem with every run of other characters made one '_'."""
    path = tmp_path / file_name
    path.write_text("protocol: {speeds: [0.25]}\n", encoding="utf-8")
    problem = load_problem(path)
    assert problem.name == name
    assert Problem.model_validate({"name": problem.name}).name == name  # a valid name


def test_a_file_name_without_letters_is_a_message_about_the_file_name(tmp_path, capsys):
    path = tmp_path / "(( )).yaml"
    path.write_text("protocol: {speeds: [0.25]}\n")
    assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert "file name gives no study name" in err and "name:" in err
