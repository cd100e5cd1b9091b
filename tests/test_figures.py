"""The figure process (hexopt.app.figures): figures drawn apart, the same files, errors
and a dead process handled as drawing here would."""

import json
import os
import time

import pytest

from hexopt.app.figures import FigureProcess, spare_core

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
WARM = ("figure_warm",)  # imported by the process, never by this one
needs_two_cores = pytest.mark.skipif(not spare_core(), reason="one core: figures drawn here")


@needs_two_cores
def test_figures_are_drawn_in_another_process(tmp_path):
    out = tmp_path / "pid"
    with FigureProcess(True, WARM) as figs:
        assert figs.separate
        figs.draw("figure_targets:write_pid", out)
    assert int(out.read_text()) != os.getpid()  # written before the exit returned


def test_without_a_process_a_figure_is_drawn_here_and_now(tmp_path):
    out = tmp_path / "pid"
    with FigureProcess(False, WARM) as figs:
        assert not figs.separate
        figs.draw("figure_targets:write_pid", out)
        assert int(out.read_text()) == os.getpid()


@needs_two_cores
def test_a_figure_error_is_raised_at_the_exit():
    with pytest.raises(ValueError, match="no such axis"):
        with FigureProcess(True, WARM) as figs:
            figs.draw("figure_targets:fail", "no such axis")


@needs_two_cores
def test_a_figure_whose_process_died_is_drawn_here(tmp_path):
    out = tmp_path / "pid"
    with FigureProcess(True, WARM) as figs:
        figs.draw("figure_targets:die_unless", os.getpid(), out)
    assert int(out.read_text()) == os.getpid()


@needs_two_cores
def test_an_interrupt_kills_the_process_at_once():
    figs = FigureProcess(True, WARM)
    procs = list(figs._pool.executor._processes.values())
    t = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        with figs:
            figs.draw("figure_targets:sleep", 60)
            raise KeyboardInterrupt
    for p in procs:
        p.join(10)
        assert not p.is_alive()
    assert time.perf_counter() - t < 10


@needs_two_cores
def test_a_branch_figure_drawn_apart_has_the_same_bytes(tmp_path):
    with open(os.path.join(ROOT, "results", "protocol4", "solution.json")) as fh:
        doc = json.load(fh)
    from hexopt.app.problem import Problem
    law = Problem.model_validate(doc["problem_settings"]).frequency_law()
    with FigureProcess(True, WARM) as figs:
        assert figs.separate
        figs.draw("hexopt.plots.bifurcation:protocol_figure", doc, law, tmp_path / "apart.png")
    from hexopt.plots.bifurcation import protocol_figure
    protocol_figure(doc, law, tmp_path / "here.png")
    assert (tmp_path / "apart.png").read_bytes() == (tmp_path / "here.png").read_bytes()


@needs_two_cores
def test_a_figure_sent_to_a_dead_process_is_drawn_here_at_the_exit(tmp_path):
    """Not at once: the caller may send a figure before writing its results, and a
    figure's error must not come before them."""
    import signal
    out = tmp_path / "pid"
    with FigureProcess(True, WARM) as figs:
        (proc,) = figs._pool.executor._processes.values()
        os.kill(proc.pid, signal.SIGKILL)
        proc.join(10)
        time.sleep(0.5)  # the executor notices (a later submit raises BrokenProcessPool)
        figs.draw("figure_targets:write_pid", out)
        assert not out.exists()
    assert int(out.read_text()) == os.getpid()
