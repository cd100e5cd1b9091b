"""The figure process (hexopt.app.figures): figures drawn apart, the same files, errors
and a dead process handled as drawing here would."""

import json
import os
import time

import pytest

from hexopt.app.figures import FigureProcess
from hexopt.cores import usable_cores

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
WARM = ("figure_warm",)  # imported by the process, never by this one
needs_two_cores = pytest.mark.skipif(usable_cores() < 2, reason="one core: figures drawn here")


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
@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads /proc")
def test_an_interrupt_kills_the_process_at_once():
    figs = FigureProcess(True, WARM)
    procs = list(figs._pool.executor._processes.values())
    t = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        with figs:
            figs.draw("figure_targets:sleep", 60)
            raise KeyboardInterrupt
    for p in procs:
        while not _dead(p.pid) and time.perf_counter() - t < 10:
            time.sleep(0.05)
        assert _dead(p.pid)
    assert time.perf_counter() - t < 10


def _dead(pid) -> bool:
    """Whether process ``pid`` has ended (gone, or a zombie nobody reaped yet).  Not
    ``Process.is_alive()``: the executor's own thread reaps its workers, and a second
    ``waitpid`` racing it reads "alive"."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            state = fh.read().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):  # gone (ESRCH: reaped while read)
        return True
    return state in ("Z", "X")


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
