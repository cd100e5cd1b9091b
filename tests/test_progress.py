"""Progress covers the whole run phase by phase, and ``-v`` logs what each phase does
(issue 14: the bar covered 1.4 s of about 60 s, and ``-v`` logged nothing)."""

import logging
import re

from hexopt.app.problem import load_problem
from hexopt.app.runner import run_phases
from hexopt.cli import main

PHASES = ["sweep", "bifurcations", "circling families", "circling search", "outputs"]


def test_the_phases_follow_the_problem_file():
    p = load_problem("problems/protocol1.yaml")
    assert run_phases(p) == PHASES
    q = load_problem("problems/max_margin.yaml", ["analysis.circling=false",
                                                  "analysis.bifurcations=false"])
    assert run_phases(q) == ["sweep", "optimum", "outputs"]


def test_verbose_logs_every_phase_and_point_and_the_bars_name_each_phase(tmp_path, capsys,
                                                                         caplog):
    """Protocol I at 0.2 and 0.25 m/s brackets its pitchfork (0.2074 m/s): every phase has
    work.  Each phase is logged at its start (what it does) and end (its time), in order;
    each sweep point has its own line; the bars carry the phase labels."""
    caplog.set_level(logging.DEBUG, logger="hexopt")
    assert main(["solve", "problems/protocol1.yaml", "--set", "protocol.speeds=[0.2,0.25]",
                 "--set", "output.figures=false", "--out", str(tmp_path / "out"), "-v"]) == 0
    text = [r.getMessage() for r in caplog.records if r.levelno == logging.DEBUG]
    done = [m for m in text if re.search(r"\] [a-z ]+: done in [0-9.]+ s$", m)]
    assert [re.search(r"\[(\d)/5\] ([a-z ]+):", m).group(2) for m in done] == PHASES
    for k, name in enumerate(PHASES, 1):
        start = next(i for i, m in enumerate(text) if f"[{k}/5] {name}:" in m)
        assert "done in" not in text[start]            # the start says what it does
    assert sum(bool(re.match(r"V_des = 0\.2(5)? m/s, f = 10 Hz: found", m)) for m in text) == 2
    assert any(m.startswith("pitchfork at V_des = 0.207") for m in text)
    err = capsys.readouterr().err
    for k, name in enumerate(PHASES, 1):
        assert f"protocol1 [{k}/5] {name}" in err
