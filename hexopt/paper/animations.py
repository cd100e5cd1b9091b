"""Animations for ``hexopt reproduce --only animations`` (issue 16).

Writes into the output root, each GIF with its JSON sidecar (frames, fps, slow-down,
strides, the gaits, render time):

- ``anim_preferred.gif``: the preferred gait (``problems/preferred.yaml``, 0.25 m/s, 10 Hz);
- ``anim_perturb_theta.gif``: its recovery after theta is doubled at a touchdown (Fig. 9);
- ``anim_circling_pair.gif``: the two mirror-image circling gaits of protocol IV at
  0.35 m/s (protocol II's at 0.35 m/s if protocol IV's solution has none), side by side;
- ``anim_orbit3_protocol1.gif``: the period-3 orbit of protocol I at 0.16 m/s, read from
  ``protocol1/solution.json`` or, when that has none, found and solved as the circling search
  does (:func:`hexopt.analysis.circling_search.circling_from_simulation`);
- ``anim_max_margin_vs_paper.gif``: the ``max_margin`` optimum (``problems/max_margin.yaml``,
  feet free within +-3 mm) beside the paper's design at the same speed.
  ``anim_max_margin_vs_paper_perturbed.gif``: both after xdot is doubled at a touchdown
  (Fig. 10), the optimum's recovery against the paper design's;
- ``anim_oc_max_margin_vs_paper.gif``: the optimal-control optimum of
  ``problems/oc_max_margin.yaml`` (free l_i, d_i schedules and feet, forces within 10 % of
  the measured pattern) beside the paper's design, simulated with its own schedules.

The protocol solutions come from the ``paper`` part (``<out>/protocol4/solution.json`` and
so on), which should run first.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from hexopt.app.animate import animate, load_gait
from hexopt.errors import ProblemError

PROBLEMS = Path(__file__).resolve().parents[2] / "problems"
#: Frame settings shared by the animations: modest resolution keeps each GIF under 2 MB.
DPI, FPS = 72, 20


def _solution(out: Path, name: str) -> Path:
    path = out / name / "solution.json"
    if not path.exists():
        raise ProblemError(f"{path} is missing: run `hexopt reproduce --only paper` first")
    return path


def _circling_pair(out: Path) -> dict:
    errors = []
    for name in ("protocol4", "protocol2"):
        try:
            path = _solution(out, name)
            load_gait(path, "circling@0.35"), load_gait(path, "circling-@0.35")
        except ProblemError as err:
            errors.append(str(err))
            continue
        return animate(path, "circling@0.35", compare="circling-@0.35", strides=5, fps=FPS,
                       slow=20.0, camera="fixed", dpi=DPI, out=out / "anim_circling_pair.gif",
                       title=f"{name}: the two circling gaits at V_des = 0.35 m/s")
    raise ProblemError("no circling gait pair at 0.35 m/s: " + "; ".join(errors))


def _orbit_file(out: Path, tmp: Path) -> Path:
    """A solution document holding protocol I's period-3 orbit at 0.16 m/s."""
    path = out / "protocol1" / "solution.json"
    if path.exists():
        doc = json.loads(path.read_text(encoding="utf-8"))
        if any(abs(o.get("V_des", 0) - 0.16) < 1e-9 and o.get("success")
               for o in doc.get("periodic_orbits") or []):
            return path
    from hexopt.analysis.circling_search import circling_from_simulation
    from hexopt.analysis.gait import solve_gait
    from hexopt.app.problem import load_problem
    from hexopt.app.runner import solver_options
    from hexopt.params import Design
    problem = load_problem(PROBLEMS / "protocol1.yaml")
    params, opts, design = problem.params(), solver_options(problem), Design(0.16, 10.0)
    straight = solve_gait(params, design, opts)
    found = circling_from_simulation(params, design, straight.fixed_point, opts)
    if found["orbit"] is None:
        raise ProblemError("protocol I at 0.16 m/s: the kicked run settled to no periodic "
                           f"orbit ({found['record'].get('message', found['record'])})")
    doc = {"problem_settings": problem.to_dict(), "gaits": [], "periodic_orbits": [found["orbit"]]}
    tmp_path = tmp / "protocol1_orbit.json"
    tmp_path.write_text(json.dumps(doc), encoding="utf-8")
    return tmp_path


def _optimum_vs_paper(out: Path) -> dict:
    solved = out / "max_margin" / "solution.json"
    source = solved if solved.exists() else PROBLEMS / "max_margin.yaml"
    opt = load_gait(source, "optimum")
    paper = load_gait(source, "straight@0.25")
    labels = [f"max_margin optimum: spectral radius {opt.info['spectral_radius']:.3f}",
              f"paper's design: spectral radius {paper.info['spectral_radius']:.3f}"]
    title = "V_des = 0.25 m/s, f = 10 Hz: feet moved within 3 mm (left) against Table 1 (right)"
    common = dict(compare="straight@0.25", fps=FPS, dpi=DPI, labels=labels)
    return {"max_margin_vs_paper": animate(source, "optimum", strides=3, slow=20.0, title=title,
                                           out=out / "anim_max_margin_vs_paper.gif", **common),
            "max_margin_vs_paper_perturbed": animate(
                source, "optimum", strides=5, slow=10.0, out=out / "anim_max_margin_vs_paper_perturbed.gif",
                perturb={"stride": 1, "variable": "xdot", "factor": 2.0},
                title="both with xdot doubled at the 2nd left touchdown (Fig. 10)",
                **common)}


def _actuation_vs_paper(out: Path) -> dict:
    labels = ["optimal actuation: maximum margin", "paper's inputs and feet"]  # one solve only
    title = ("V_des = 0.25 m/s: free l_i, d_i within 10 % of the measured forces (left) "
             "against the paper's (right)")
    return animate(PROBLEMS / "oc_max_margin.yaml", "optimum", strides=3, slow=20.0, fps=FPS,
                   dpi=DPI, title=title, labels=labels,
                   compare=(PROBLEMS / "preferred.yaml", "straight@0.25"),
                   out=out / "anim_oc_max_margin_vs_paper.gif")


def _preferred(out: Path) -> dict:
    return {"preferred": animate(PROBLEMS / "preferred.yaml", "straight@0.25", strides=3,
                                 fps=FPS, slow=20.0, dpi=DPI, out=out / "anim_preferred.gif")}


def _perturb_theta(out: Path) -> dict:
    return {"perturb_theta": animate(
        PROBLEMS / "preferred.yaml", "straight@0.25", strides=6, fps=FPS, slow=10.0, dpi=DPI,
        camera="follow", perturb={"stride": 1, "variable": "theta", "factor": 2.0},
        out=out / "anim_perturb_theta.gif",
        title="preferred gait: theta doubled at the 2nd left touchdown")}


def _pair(out: Path) -> dict:
    return {"circling_pair": _circling_pair(out)}


def _orbit3(out: Path) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        return {"orbit3": animate(_orbit_file(out, Path(tmp)), "orbit@0.16", strides=3, fps=FPS,
                                  slow=20.0, dpi=DPI, camera="fixed",
                                  out=out / "anim_orbit3_protocol1.gif")}


def _actuation(out: Path) -> dict:
    return {"oc_max_margin_vs_paper": _actuation_vs_paper(out)}


#: The animations, each job writing one or two files; slowest first (the optimal-control
#: optimum is solved afresh, about half the part's time).
JOBS = (_actuation, _optimum_vs_paper, _pair, _perturb_theta, _preferred, _orbit3)
#: Order of the entries in the returned summary.
ORDER = ("preferred", "perturb_theta", "circling_pair", "orbit3", "max_margin_vs_paper",
         "max_margin_vs_paper_perturbed", "oc_max_margin_vs_paper")


def _job(item) -> dict:
    """One job of :data:`JOBS` (a picklable point of :func:`paper_animations`)."""
    job, out = item
    return {"status": "ok", "docs": job(Path(out))}


def paper_animations(out_dir="results", workers=1) -> dict:
    """Write the animations of the module docstring into ``out_dir``.

    ``workers`` processes share the jobs of :data:`JOBS` (each renders what it renders
    alone).

    Returns
    -------
    dict
        Per animation: file, size [bytes], frames and render time [s].

    Raises
    ------
    RuntimeError
        If a job failed (the others are written first); the message says why.
    """
    from hexopt.app.parallel import map_all
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    res = map_all(_job, [(job, str(out)) for job in JOBS],
                  keys=[j.__name__.strip("_") for j in JOBS], what="animations",
                  workers=workers, progress=False)
    docs = {k: d for r in res for k, d in r["docs"].items()}
    return {k: {"file": Path(docs[k]["path"]).name, "bytes": docs[k]["bytes"],
                "frames": docs[k]["frames"], "render_s": round(docs[k]["time_s"]["total"], 2)}
            for k in ORDER}
