"""``hexopt reproduce``: regenerate every figure and table in ``results/``.

Each part is independent; a part that fails is reported and the others still run.
``results/README.md`` is rewritten as the index, each entry with the command that made it.
"""

from __future__ import annotations

import importlib
import time
import traceback
from pathlib import Path

from hexopt.io import write_text_atomic

#: part -> (module, function, what it makes)
PARTS = {
    "simulation": ("hexopt.studies.simulate", "paper_figures",
                   "Figs. 5, 6, 7, 9, 10 (design path, inputs, steady gait, perturbation recovery), simulation_facts.json"),
    "paper": ("hexopt.studies.paper", None,
              "protocol1-4, protocol4_outward, upright solution folders; Figs. 11, 12, 13; claims.md"),
    "region": ("hexopt.studies.region", "run_region",
               "Fig. 14 stability region in the (V_des, f) plane, region.json"),
    "sect43": ("hexopt.studies.sect43", "run_sect43",
               "Fig. 15 moments and the Sect. 4.3 design study, sect43_report.md"),
}


def _paper(out, workers, progress):
    from hexopt.studies.paper import claims_table, figures, run_all
    docs = run_all(out, progress=progress)
    figures(docs, out)
    claims_table(docs, Path(out) / "claims.md")
    return {"runs": sorted(docs)}


def run_reproduce(out_dir="results", only=None, workers=1, progress=True) -> dict:
    """Run the parts named in ``only`` (default: all) into ``out_dir``.

    Returns
    -------
    dict
        ``parts`` (per part: status, time_s, message) and ``summary`` (n_points = parts
        run, n_failed).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = list(only) if only else list(PARTS)
    unknown = [n for n in names if n not in PARTS]
    if unknown:
        raise ValueError(f"unknown part(s) {unknown}; choose from {list(PARTS)}")
    report = {}
    for name in names:
        module, func, _ = PARTS[name]
        t = time.perf_counter()
        try:
            if name == "paper":
                info = _paper(out, workers, progress)
            else:
                fn = getattr(importlib.import_module(module), func)
                kwargs = {"workers": workers} if name == "region" else {}
                info = fn(out, **kwargs) if kwargs else fn(out)
            report[name] = {"status": "ok", "time_s": time.perf_counter() - t,
                            "message": str(info)[:500] if info else ""}
        except Exception as exc:  # report and go on: nothing else is lost
            report[name] = {"status": "failed", "time_s": time.perf_counter() - t,
                            "message": f"{type(exc).__name__}: {exc}",
                            "traceback": traceback.format_exc(limit=5)}
    write_index(out)
    failed = sum(r["status"] != "ok" for r in report.values())
    return {"parts": report, "summary": {"n_points": len(report), "n_failed": failed}}


INDEX_HEAD = """# results/

Everything here is regenerated from `problems/` by `hexopt reproduce` (all parts) or
`hexopt reproduce --only PART`. Units are SI (m, s, rad, N, N m, kg). Numbers that differ
from the paper are discussed in `claims.md` and `sect43_report.md`.

| file | what | command |
|---|---|---|
"""


def write_index(out):
    """Write ``out/README.md`` listing the files present and the command for each."""
    out = Path(out)
    made_by = {
        "fig05": "simulation", "fig06": "simulation", "fig07": "simulation", "fig09": "simulation",
        "fig10": "simulation", "simulation_facts": "simulation", "fig11": "paper", "fig12": "paper",
        "fig13": "paper", "claims": "paper", "fig14": "region", "region": "region",
        "fig15": "sect43", "sect43": "sect43",
    }
    rows = []
    for f in sorted(out.iterdir()):
        if f.name == "README.md" or f.name.startswith("."):
            continue
        part = next((p for k, p in made_by.items() if f.name.startswith(k)), None)
        if f.is_dir() and (f / "solution.json").exists():
            part, what = "paper", "solution.json, schedules and branch figure of problems/" + f.name
            cmd = f"`hexopt solve problems/{f.name.split('_')[0]}.yaml`" if f.name != "protocol4_outward" \
                else "`hexopt solve problems/protocol4.yaml --set name=protocol4_outward --set protocol.touchdown=outward`"
        elif part is None:
            continue
        else:
            what = PARTS[part][2]
            cmd = f"`hexopt reproduce --only {part}`"
        rows.append(f"| `{f.name}` | {what} | {cmd} |")
    write_text_atomic(out / "README.md", INDEX_HEAD + "\n".join(rows) + "\n")
