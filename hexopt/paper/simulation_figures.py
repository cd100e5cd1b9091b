"""The paper's simulation figures: Figs. 5, 6, 7, 9 and 10, and ``simulation_facts.json``.

The design path and inputs (Figs. 5-6), the steady gait (Fig. 7) and the recovery from the
perturbations of Figs. 9-10, with the facts they rest on.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from hexopt.analysis.gait import Gait, solve_gait
from hexopt.app.simulate import STATE_NAMES, Perturbation, simulate_gait
from hexopt.model.dynamics import model
from hexopt.params import V_PREF, Design, Params
from hexopt.sim.simulator import Simulator, design_touchdown_state


def design_stride(params: Params, design: Design, samples=201) -> dict:
    """Design path of eq. (9) and inputs of eqs. (10)-(11) over one stride.

    The right half-stride is the mirror image of the left one (eq. 3) about the lateral
    position at the right touchdown.

    Returns
    -------
    dict
        ``tau`` (samples,) [s]; ``t``, ``x``, ``y`` (2, samples) [s, m] for the left and
        right half-strides; ``d``, ``l`` (3, samples) [m] of legs 1-3; ``Fx``, ``Fy``
        (3, samples) [N] design forces.
    """
    mdl = model(params)
    p = mdl.layout.pack(params, design)
    half = math.pi / design.omega
    tau = np.linspace(0.0, half, samples)
    x, y, _, _, Fx, Fy, d, l = (np.asarray(v) for v in mdl.design.map(samples)(tau[None, :], p))
    x, y = x.ravel(), y.ravel()
    xR, yR = x[-1] - (x - x[0]), y[-1] + (y - y[0])
    return {"tau": tau, "t": np.vstack([tau, half + tau]), "x": np.vstack([x, xR]),
            "y": np.vstack([y, yR]), "d": d, "l": l, "Fx": Fx, "Fy": Fy}


def design_touchdown_facts(params: Params, design: Design, samples=20001) -> dict:
    """Why the first stance from the design touchdown state outlasts pi/Omega.

    Simulates that stance, takes the sample nearest to pi/Omega, and evaluates the leg
    forces there for the simulated state and for the design state with only theta (or only
    the COM position) replaced by the simulated one.
    """
    mdl = model(params)
    p = mdl.layout.pack(params, design)
    sim = Simulator(params, design)
    s0 = design_touchdown_state(params, design)
    st = sim.stance(s0, 1, 0.0, samples)
    half = math.pi / design.omega
    i = int(np.argmin(np.abs(st.t - half)))
    tau, s = float(st.t[i]), st.s[i]
    xd, yd, vxd, vyd = (float(v) for v in mdl.design(tau, p)[:4])
    s_design = np.array([xd, yd, 0.0, vxd, vyd, 0.0])
    force = lambda state: [float(f) for f in np.asarray(mdl.forces(state, tau, s0[:3], 1, p)).ravel()]
    only_theta = s_design.copy()
    only_theta[2] = s[2]
    only_pos = s_design.copy()
    only_pos[:2] = s[:2]
    runs = sim.run(s0, strides=3)
    return {
        "touchdown_state": dict(zip(STATE_NAMES, map(float, s0))),
        "first_liftoff_leg": st.liftoff_leg, "first_stance_duration_s": st.duration,
        "half_period_s": half, "first_stance_runs_past_kink": st.duration > half,
        "at_kink": {"tau_s": tau, "state": dict(zip(STATE_NAMES, map(float, s))),
                    "theta_deg": math.degrees(s[2]),
                    "forces_N": force(s), "forces_design_state_N": force(s_design),
                    "forces_design_but_simulated_theta_N": force(only_theta),
                    "forces_design_but_simulated_position_N": force(only_pos)},
        "first_stances": [{"liftoff_leg": r.liftoff_leg, "duration_s": r.duration} for r in runs],
        "explanation": (
            "The design touchdown state has theta = omega = 0, but the yaw moment of the "
            "left tripod is not zero, so with the Table 1 inertia the body turns clockwise "
            f"by {abs(math.degrees(s[2])):.1f} deg by pi/Omega. Rotating the body swings the "
            "hips d_i e2 towards the feet: every leg is shorter than l_i(pi/Omega), so all "
            "three axial forces are positive at the kink (theta alone gives nearly the same "
            "forces; the COM position error alone gives forces of either sign and a tenth of "
            "the size). The design forces only touch zero at pi/Omega (|sin| in eq. 11), so "
            "no force crosses zero there; after the kink l_i grows again and the stance "
            "lasts until the hind-leg force crosses zero."),
    }


def input_facts(params: Params, design: Design, samples=2001) -> dict:
    """Ranges and means of d_i(t), l_i(t) over a design stance (Fig. 6 and its text)."""
    ds = design_stride(params, design, samples)
    d, l = ds["d"], ds["l"]
    legs = ("1", "2", "3")
    return {
        "d_range_m": dict(zip(legs, map(float, d.max(1) - d.min(1)))),
        "d_change_m": dict(zip(legs, map(float, d[:, -1] - d[:, 0]))),
        "d_start_m": dict(zip(legs, map(float, d[:, 0]))),
        "d_end_m": dict(zip(legs, map(float, d[:, -1]))),
        "l_mean_m": dict(zip(legs, map(float, l.mean(1)))),
        "l_mean_ordered_1_lt_2_lt_3": bool(l.mean(1)[0] < l.mean(1)[1] < l.mean(1)[2]),
        "paper": "d_2 'varies by over 3 cm' (Sect. 2.3); l_1 < l_2 < l_3 on average",
        "note": ("Eqs. (9)-(10) with Table 1 give a middle-hip range of "
                 f"{100 * (d[1].max() - d[1].min()):.2f} cm (touchdown to liftoff "
                 f"{100 * (d[1, -1] - d[1, 0]):.2f} cm), a little under the paper's 'over 3 cm'."),
    }


def paper_figures(out_dir="results", *, params: Params | None = None, perturb_strides=40,
                  steady_strides=3) -> dict:
    """Redraw Figs. 5, 6, 7, 9, 10 into ``out_dir`` and write ``simulation_facts.json``.

    Parameters
    ----------
    out_dir : path
    params : Params, optional
        Default Table 1.
    perturb_strides : int
        Strides integrated after the perturbation of Figs. 9-10.
    steady_strides : int
        Strides of steady running (from the fixed point) shown in Fig. 7 and before the
        perturbation.

    Returns
    -------
    dict
        The facts written to ``simulation_facts.json``.
    """
    from hexopt.results.io import to_jsonable, write_json_atomic
    from hexopt.plots import simulation as plots

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    params = params or Params()
    design = Design(V_des=V_PREF, f_hz=10.0)
    ds = design_stride(params, design)
    plots.save_figure(plots.plot_design_path(ds["t"], ds["x"], ds["y"], design.V_des),
                      out / "fig05_design_path.png")
    plots.save_figure(plots.plot_inputs(ds["tau"], ds["d"], ds["l"], design.V_des, design.omega,
                                        params.k), out / "fig06_inputs.png")

    gait: Gait = solve_gait(params, design)
    s_fp = gait.touchdown_state() if gait.success else None
    steady = simulate_gait(params, design, s0=s_fp, strides=steady_strides)
    plots.save_figure(plots.plot_steady_gait(steady), out / "fig07_steady_gait.png")

    facts = {"V_des_mps": design.V_des, "f_hz": design.f_hz,
             "design_touchdown": design_touchdown_facts(params, design),
             "inputs": input_facts(params, design),
             "steady_gait": {"found": gait.success, "message": gait.message,
                             "fixed_point": dict(zip(("v", "delta", "theta", "omega"),
                                                     map(float, gait.fixed_point))),
                             "liftoff_legs": gait.liftoff_legs,
                             "stance_durations_s": [float(T) for T in gait.stance_durations],
                             "mean_speed_mps_nlp": gait.mean_speed,
                             "mean_speed_mps_simulated": steady.mean_speed(),
                             "paper_mean_speed_mps": 0.26},
             "perturbations": {}}
    for var, name in (("theta", "fig09_perturb_theta.png"), ("xdot", "fig10_perturb_xdot.png")):
        pert = Perturbation(stride=steady_strides, variable=var, factor=2.0)
        res = simulate_gait(params, design, s0=s_fp, strides=steady_strides + perturb_strides,
                            samples=60, perturbation=pert)
        plots.save_figure(plots.plot_perturbation(res), out / name)
        sec = res.section_states()
        k = pert.stride
        facts["perturbations"][var] = {
            "success": res.success, "stride": k, "factor": 2.0,
            "before": dict(zip(STATE_NAMES, map(float, res.liftoff_states[2 * k - 1]
                                                 if k else s_fp))),
            "after": dict(zip(STATE_NAMES, map(float, res.touchdown_states[2 * k]))),
            "strides_after": perturb_strides,
            "final_section_state": dict(zip(("v", "delta", "theta", "omega"),
                                            map(float, sec[-1]))),
            "distance_to_fixed_point_v_delta_omega": float(np.max(np.abs(
                (sec[-1] - gait.fixed_point)[[0, 1, 3]]))) if gait.success else None,
            "theta_final_minus_fixed_point_rad": float(sec[-1][2] - gait.fixed_point[2]),
            "liftoff_legs_after": sorted(set(map(int, res.liftoff_legs[2 * k:]))),
        }
    write_json_atomic(out / "simulation_facts.json", facts)
    return to_jsonable(facts)
