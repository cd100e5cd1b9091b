"""Stride animations (hexopt.app.animate, hexopt.plots.animation, ``hexopt animate``).

The frames must show the trajectory the solver verified, with the model's physics: the
feet are checked against docs/design.md's rule (Conventions, Feet) from touchdown states of
an independent simulator run, the forces against the model's CasADi ``forces`` function
and against k (l - |hip - foot|) from the drawn points, the hips against the model's d_i(tau),
and the frame count against the timing formula of the module docstring.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from hexopt.app.animate import (GaitKind, GaitSelector, Timing, animate, load_gait,
                                stride_frames)
from hexopt.cli import main
from hexopt.errors import ParameterError, ProblemError, SolveError
from hexopt.model.dynamics import model
from hexopt.params import LAYOUT
from hexopt.sim.simulator import Simulator

ROOT = Path(__file__).resolve().parents[1]
PREFERRED = ROOT / "problems" / "preferred.yaml"
PROTOCOL1 = ROOT / "results" / "protocol1" / "solution.json"
STRIDES, FPS, SLOW = 2, 20, 10.0


@pytest.fixture(scope="module")
def preferred():
    gait = load_gait(PREFERRED)
    frames, timing = stride_frames(gait, STRIDES, fps=FPS, slow=SLOW)
    # Touchdown states from an independent run of the simulator from the same start.
    stances = Simulator(gait.params, gait.design).run(gait.touchdown_state, STRIDES)
    return gait, frames, timing, stances


def test_selectors_parse_and_print():
    assert GaitSelector.parse("straight@0.25") == GaitSelector(GaitKind.STRAIGHT, 0.25, 1)
    assert GaitSelector.parse("circling-@0.35") == GaitSelector(GaitKind.CIRCLING, 0.35, -1)
    assert GaitSelector.parse("orbit@.16").V_des == 0.16
    assert str(GaitSelector.parse("optimum")) == "optimum"
    for bad in ("straight", "circling@x", "0.25", "orbit@0.16@1"):
        with pytest.raises(ParameterError):
            GaitSelector.parse(bad)


def test_starts_at_the_verified_fixed_point(preferred):
    gait, frames, _, stances = preferred
    assert gait.selector == GaitSelector(GaitKind.STRAIGHT, 0.25)
    assert gait.info["verification"] == "simulation reproduces the gait"
    np.testing.assert_array_equal(frames.state[0], gait.touchdown_state)
    # The simulator's liftoff times are the stance boundaries of the frames.
    np.testing.assert_allclose(frames.durations[:2 * STRIDES],
                               [st.duration for st in stances], rtol=0, atol=1e-15)
    assert frames.return_error is not None and frames.return_error < 1e-6


def test_feet_fixed_during_stance_at_the_touchdown_pose(preferred):
    gait, frames, _, stances = preferred
    b = np.asarray(gait.design.feet_of(gait.params), float)
    for k, st in enumerate(stances):
        sel = frames.stance == k
        assert sel.sum() >= 5
        feet = frames.feet[sel]
        assert np.max(np.abs(feet - feet[0])) <= 1e-12
        # docs/design.md, Conventions: p_i = r(t_td) + R(theta(t_td)) b_i, legs 4-6 mirrored.
        x, y, th = st.s0[:3]
        bb = b if st.sigma > 0 else b * [-1.0, 1.0]
        R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
        expect = np.array([x, y]) + bb @ R.T
        assert np.max(np.abs(feet - expect)) <= 1e-12
        assert set(frames.legs[sel].ravel()) == ({1, 2, 3} if st.sigma > 0 else {4, 5, 6})


def test_drawn_forces_are_the_models(preferred):
    gait, frames, _, stances = preferred
    mdl, p = model(gait.params), LAYOUT.pack(gait.params, gait.design)
    k_spring = gait.params.k
    for j in range(len(frames.t)):
        st = stances[frames.stance[j]]
        F = np.asarray(mdl.forces(frames.state[j], frames.tau[j], st.s0[:3], st.sigma, p)).ravel()
        np.testing.assert_allclose(frames.F[j], F, rtol=0, atol=1e-14)
        q = frames.hips[j] - frames.feet[j]
        L = np.hypot(q[:, 0], q[:, 1])
        np.testing.assert_allclose(frames.F[j], k_spring * (frames.l[j] - L), rtol=0, atol=1e-14)
        np.testing.assert_allclose(frames.force[j], frames.F[j][:, None] * q / L[:, None],
                                   rtol=0, atol=1e-14)
    assert np.nanmax(frames.F) > 1e-3  # forces of a few mN are drawn


def test_hips_move_along_the_body_axis_by_d(preferred):
    gait, frames, _, _ = preferred
    mdl, p = model(gait.params), LAYOUT.pack(gait.params, gait.design)
    th = frames.state[:, 2]
    e1 = np.stack([np.cos(th), np.sin(th)], axis=-1)
    e2 = np.stack([-np.sin(th), np.cos(th)], axis=-1)
    rel = frames.hips - frames.com[:, None, :]
    np.testing.assert_allclose(np.einsum("nij,nj->ni", rel, e1), 0.0, atol=1e-15)
    d_model = np.array([np.asarray(mdl.design(tau, p)[6]).ravel() for tau in frames.tau])
    np.testing.assert_allclose(np.einsum("nij,nj->ni", rel, e2), d_model, rtol=0, atol=1e-15)
    assert np.ptp(frames.d[:, 0]) > 1e-3  # the hips do move


def test_frame_count_and_timing(preferred):
    gait, frames, timing, _ = preferred
    dt = 1.0 / (FPS * SLOW)
    n = math.floor(STRIDES * gait.stride_period / dt + 1e-9) + 1
    assert timing.n_frames == len(frames.t) == n
    np.testing.assert_allclose(frames.t, np.arange(n) * dt, rtol=0, atol=1e-15)
    assert timing.video_seconds == pytest.approx(n / FPS)
    assert frames.t[-1] <= STRIDES * gait.stride_period + 1e-9
    with pytest.raises(ParameterError):
        Timing(0, SLOW, 0.1)
    with pytest.raises(ParameterError):
        Timing(FPS, -1.0, 0.1)


def test_gif_and_sidecar(tmp_path, preferred):
    gait = preferred[0]
    fps, slow = 10, 4.0
    doc = animate(PROTOCOL1, "straight@0.25", out=tmp_path / "a.gif", strides=1, fps=fps,
                  slow=slow, dpi=30)
    from PIL import Image
    n = math.floor(gait.stride_period * fps * slow + 1e-9) + 1
    with Image.open(tmp_path / "a.gif") as im:
        assert im.format == "GIF" and im.n_frames == n
        assert im.info["duration"] == 1000 // fps
    side = json.loads((tmp_path / "a.json").read_text())
    assert side["frames"] == n and side["fps"] == fps and side["slow_down"] == slow
    assert side["strides"] == 1 and side["gaits"][0]["selector"] == "straight@0.25"
    assert side["bytes"] == (tmp_path / "a.gif").stat().st_size == doc["bytes"]


def test_period3_orbit_has_its_liftoff_legs():
    doc = json.loads(PROTOCOL1.read_text())
    orbit = next(o for o in doc["periodic_orbits"] if abs(o["V_des"] - 0.16) < 1e-9)
    gait = load_gait(PROTOCOL1, "orbit@0.16")
    assert gait.period_strides == 3
    frames, _ = stride_frames(gait, 3, fps=5, slow=5.0)
    assert list(frames.liftoff_legs[:6]) == orbit["liftoff_legs"]
    np.testing.assert_allclose(frames.durations[:6], orbit["stance_durations"], atol=1e-8)


def test_circling_pair_turns_both_ways():
    left = load_gait(PROTOCOL1, "circling@0.13")
    right = load_gait(PROTOCOL1, "circling-@0.13")
    fl, _ = stride_frames(left, 1, fps=5, slow=5.0)
    fr, _ = stride_frames(right, 1, fps=5, slow=5.0)
    assert left.delta_theta_period > 0 > right.delta_theta_period
    assert fl.return_error < 1e-6 and fr.return_error < 1e-6


def _doc_with(tmp_path, change):
    doc = json.loads(PROTOCOL1.read_text())
    change(doc)
    path = tmp_path / "solution.json"
    path.write_text(json.dumps(doc))
    return path


def _at(doc, V):
    return next(g for g in doc["gaits"] if g["symmetric"] and abs(g["V_des"] - V) < 1e-9)


def test_failed_gait_is_refused(tmp_path, capsys):
    def fail(doc):
        g = _at(doc, 0.25)
        g["success"], g["message"] = False, "NLP failed: test"
    path = _doc_with(tmp_path, fail)
    with pytest.raises(SolveError, match="failed"):
        load_gait(path, "straight@0.25")
    rc = main(["animate", str(path), "--gait", "straight@0.25", "--out", str(tmp_path / "x.gif")])
    err = capsys.readouterr().err
    assert rc == 1 and "NLP failed: test" in err and "Traceback" not in err
    assert not (tmp_path / "x.gif").exists()


def test_gait_not_the_verified_one_is_refused(tmp_path):
    def nudge(doc):
        _at(doc, 0.25)["fixed_point"]["v"] += 1e-3
    with pytest.raises(SolveError, match="does not come back"):
        stride_frames(load_gait(_doc_with(tmp_path, nudge), "straight@0.25"), 1)


def test_bad_requests_exit_2(tmp_path, capsys):
    cases = [["--gait", "straight@0.33333"], ["--gait", "nonsense"], ["--gait", "optimum"],
             ["--camera", "sideways"], ["--format", "avi"], ["--slow", "-1"]]
    for extra in cases:
        rc = main(["animate", str(PROTOCOL1), *extra, "--out", str(tmp_path / "x.gif")])
        err = capsys.readouterr().err
        assert rc == 2 and "Traceback" not in err, (extra, err)
    main(["animate", str(PROTOCOL1), "--gait", "straight@0.33333"])
    assert "it has V_des = 0.1, " in capsys.readouterr().err
    with pytest.raises(ProblemError, match="no such file"):
        load_gait(tmp_path / "missing.json")


def test_mp4_refused_without_ffmpeg(tmp_path, capsys):
    from hexopt.plots.animation import mp4_available
    if mp4_available():
        pytest.skip("ffmpeg is installed here")
    rc = main(["animate", str(PROTOCOL1), "--format", "mp4", "--out", str(tmp_path / "x.mp4")])
    assert rc == 2 and "ffmpeg" in capsys.readouterr().err


def test_speed_without_a_gait_is_refused(tmp_path, capsys):
    rc = main(["animate", str(PREFERRED), "--set", "protocol.speeds=[50]",
               "--out", str(tmp_path / "x.gif")])
    err = capsys.readouterr().err
    assert rc == 1 and "no gait at V_des = 50 m/s" in err and "Traceback" not in err
    assert not (tmp_path / "x.gif").exists()


def test_compare_and_perturb_from_the_command_line(tmp_path, capsys):
    out = tmp_path / "pair.gif"
    rc = main(["animate", str(PROTOCOL1), "--gait", "straight@0.25", "--compare", "straight@0.3",
               "--perturb", "xdot", "--strides", "2", "--fps", "5", "--slow", "4", "--dpi", "30",
               "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    assert "wrote" in capsys.readouterr().out
    side = json.loads(out.with_suffix(".json").read_text())
    doc = json.loads(PROTOCOL1.read_text())
    T = _at(doc, 0.25)["stride_period"]
    assert [g["selector"] for g in side["gaits"]] == ["straight@0.25", "straight@0.3"]
    assert side["perturbation"] == {"stride": 1, "variable": "xdot", "factor": 2.0}
    # Both panels span the first gait's two strides; each is perturbed at its own 2nd left
    # touchdown, one stride period in.
    assert side["frames"] == math.floor(2 * T * 5 * 4 + 1e-9) + 1
    for g, V in zip(side["gaits"], (0.25, 0.3)):
        assert g["perturbation_time_s"] == pytest.approx(_at(doc, V)["stride_period"], abs=1e-8)
    from PIL import Image
    with Image.open(out) as im:
        assert im.n_frames == side["frames"] and im.size[0] > im.size[1]  # two panels


@pytest.mark.parametrize("camera", ["follow", "fixed"])
def test_artists_show_the_frame_data(preferred, camera):
    """What the panel draws at frame j is the frame's data, in mm (relative to the COM with
    the camera following the body)."""
    import matplotlib.pyplot as plt
    from hexopt.plots.animation import animation_figure
    _, frames, timing, _ = preferred
    fig, (panel,) = animation_figure([frames], timing, camera=camera, dpi=30)
    try:
        fig.canvas.draw()
        for j in (0, len(frames.t) // 3, len(frames.t) - 1):
            panel.update(j)
            o = frames.com[j] if camera == "follow" else np.zeros(2)
            mm = lambda pts: (np.asarray(pts) - o) * 1e3
            np.testing.assert_allclose(np.column_stack(panel.feet.get_data()), mm(frames.feet[j]),
                                       atol=1e-12)
            np.testing.assert_allclose(np.column_stack(panel.hips.get_data()), mm(frames.hips[j]),
                                       atol=1e-12)
            for i, spring in enumerate(panel.springs):  # from the foot to the hip
                xy = np.column_stack(spring.get_data())
                np.testing.assert_allclose(xy[[0, -1]], mm([frames.feet[j, i], frames.hips[j, i]]),
                                           atol=1e-12)
            ticks = np.column_stack(panel.rest.get_data()).reshape(3, 3, 2)[:, :2].mean(axis=1)
            u = frames.hips[j] - frames.feet[j]
            u /= np.hypot(u[:, 0], u[:, 1])[:, None]
            np.testing.assert_allclose(ticks, mm(frames.feet[j] + frames.l[j][:, None] * u),
                                       atol=1e-9)
            trail = np.column_stack(panel.trail.get_data())
            np.testing.assert_allclose(trail, mm(frames.com[:j + 1]), atol=1e-12)
    finally:
        plt.close(fig)


def test_help_lists_the_options_with_examples(capsys):
    assert main(["animate", "--help"]) == 0
    text = capsys.readouterr().out
    for option in ("--gait", "--strides", "--slow", "--fps", "--camera", "--compare", "--perturb",
                   "--out", "--format", "example:", "hexopt animate problems/preferred.yaml"):
        assert option in text


def test_an_actuation_optimum_is_drawn_with_its_own_schedules(tmp_path):
    """The optimum of an ``actuation:`` problem (a quick one: 10 intervals, 5 basis
    functions, minimum force deviation, the feet fixed) is animated with its own model: the
    simulation from its fixed point comes back after a stride (the return check), and the
    drawn l_i, d_i are the exported schedules (hexopt solve's optimum/schedules.csv,
    interpolated independently) to 1e-9 m, not the paper's inputs (which they leave by more
    than 1e-5 m)."""
    from dataclasses import replace
    from scipy.interpolate import CubicSpline
    from hexopt.app.animate import stride_frames
    from hexopt.model.dynamics import model as paper_model
    sets = ["actuation.objective=min_force_deviation", "actuation.intervals=10",
            "actuation.knots=5", "actuation.feet_lower_m=null", "actuation.feet_upper_m=null",
            "actuation.force_band=0.25"]
    problem = tmp_path / "oc.yaml"
    problem.write_text((ROOT / "problems" / "oc_max_margin.yaml").read_text())
    assert main(["solve", str(problem), "--out", str(tmp_path / "out"), "-q",
                 *sum((["--set", s] for s in sets), [])]) == 0
    table = np.genfromtxt(tmp_path / "out" / "optimum" / "schedules.csv", delimiter=",",
                          names=True)
    g = load_gait(problem, "optimum", sets)
    assert g.model is not None and g.model.layout != LAYOUT
    frames, _ = stride_frames(g, 1, fps=40, slow=10.0)
    assert frames.return_error < 1e-5
    left = table["stance"] > 0
    drawn = frames.sigma > 0
    tau = frames.tau[drawn]
    plain = replace(g.params, values=())  # the same animal without the coefficients
    paper = paper_model(plain)
    p0 = paper.layout.pack(plain, g.design)
    for i in range(3):
        for col, out in ((f"l{i + 1}_m", frames.l), (f"d{i + 1}_m", frames.d)):
            spline = CubicSpline(table["tau_s"][left], table[col][left])
            np.testing.assert_allclose(out[drawn, i], spline(tau), rtol=0, atol=1e-9)
    d_paper = np.array([np.asarray(paper.design(t, p0)[6]).ravel() for t in tau])
    assert np.max(np.abs(d_paper - frames.d[drawn])) > 1e-5


def test_a_gait_solved_in_python_animates_like_its_file(tmp_path):
    """``animate_gait`` on a Gait from solve_gait draws the same frames as ``animate`` on the
    problem file of that gait (the same fixed point, simulation and sampling), and it
    refuses a failed gait with the same message as a file would."""
    from hexopt.analysis.gait import solve_gait
    from hexopt.app.animate import animate_gait
    from hexopt.params import Design, Params
    g = solve_gait(Params(), Design(0.25, 10.0))
    problem = tmp_path / "p.yaml"
    problem.write_text("name: p\nprotocol: {speeds: [0.25], frequency: 10.0}\n")
    a = animate_gait(g, tmp_path / "a.gif", strides=1, fps=10, dpi=30)
    b = animate(problem, "straight@0.25", out=tmp_path / "b.gif", strides=1, fps=10, dpi=30)
    assert a["frames"] == b["frames"] and a["gaits"][0]["return_error"] == pytest.approx(
        b["gaits"][0]["return_error"], rel=1e-6, abs=1e-12)
    assert a["gaits"][0]["fixed_point"] == pytest.approx(b["gaits"][0]["fixed_point"], rel=1e-9)
    bad = solve_gait(Params(), Design(0.25, 10.0), initial_durations=[0.054])
    assert not bad.success
    with pytest.raises(SolveError, match="no gait"):
        animate_gait(bad, tmp_path / "c.gif")
