"""Results on disk: atomic writes, resumable point stores, no silent overwrites."""

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.io import loadmat

from hexopt.results import io
from hexopt.results.io import (SCHEDULE_COLUMNS, PointStore, point_key, prepare_out_dir, read_json,
                       read_schedules, to_jsonable, write_json_atomic, write_schedules,
                       write_text_atomic)


def test_json_conversion():
    doc = {"a": np.float64(1.5), "b": np.arange(3), "c": np.array([1 + 2j, 3 - 1j]),
           "d": float("nan"), "e": [np.inf, np.int32(4), np.bool_(True)], 7: (1, 2)}
    assert to_jsonable(doc) == {"a": 1.5, "b": [0, 1, 2], "c": [[1.0, 2.0], [3.0, -1.0]],
                                "d": None, "e": [None, 4, True], "7": [1, 2]}
    with pytest.raises(TypeError, match="object"):
        to_jsonable(object())


def test_write_read_json(tmp_path):
    path = write_json_atomic(tmp_path / "sub" / "x.json", {"v": np.float32(0.25), "n": np.nan})
    assert read_json(path) == {"v": 0.25, "n": None}
    assert json.loads(path.read_text())  # strict JSON: no NaN tokens
    assert "NaN" not in path.read_text()


def test_atomic_write_leaves_old_file_intact(tmp_path, monkeypatch):
    path = tmp_path / "solution.json"
    write_json_atomic(path, {"old": True})

    class FillsUp:
        """A file that takes half of what is written to it, then the disk is full."""

        def __init__(self, fh):
            self.fh = fh

        def write(self, text):
            self.fh.write(text[: len(text) // 2])
            raise OSError("No space left on device")

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return self.fh.__exit__(*exc)

        def __getattr__(self, name):
            return getattr(self.fh, name)

    fdopen = io.os.fdopen
    monkeypatch.setattr(io.os, "fdopen", lambda *a, **kw: FillsUp(fdopen(*a, **kw)))
    with pytest.raises(OSError, match="No space"):
        write_json_atomic(path, {"new": True})
    monkeypatch.undo()
    assert read_json(path) == {"old": True}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["solution.json"]  # no temp left


def test_atomic_write_of_unconvertible_object_writes_nothing(tmp_path):
    path = tmp_path / "x.json"
    with pytest.raises(TypeError):
        write_json_atomic(path, {"bad": object()})
    assert list(tmp_path.iterdir()) == []


def test_write_text_atomic(tmp_path):
    path = write_text_atomic(tmp_path / "a.txt", "hello\n")
    write_text_atomic(path, "again\n")
    assert path.read_text() == "again\n"
    assert len(list(tmp_path.iterdir())) == 1


# --- PointStore ----------------------------------------------------------------------------
def test_point_store_resume(tmp_path):
    store = PointStore(tmp_path)
    assert store.done_keys() == set()
    keys = [point_key(V=v, f=10.0) for v in (0.1, 0.2, 0.3)]
    assert keys[0] == "V=0.1_f=10"
    for key in keys[:2]:  # the sweep is interrupted after two points
        store.save(key, {"V_des": float(key[2:5]), "eig": np.array([0.5 + 0.1j])})
    (tmp_path / "points" / ".V=0.3_f=10.json.abc.tmp").write_text('{"V_des"')  # killed mid-write

    resumed = PointStore(tmp_path)
    assert resumed.done_keys() == set(keys[:2])
    todo = [k for k in keys if k not in resumed.done_keys()]
    assert todo == keys[2:]
    assert resumed.load(keys[1]) == {"V_des": 0.2, "eig": [[0.5, 0.1]]}
    assert keys[0] in resumed and keys[2] not in resumed and len(resumed) == 2
    with pytest.raises(KeyError):
        resumed.load(keys[2])


@pytest.mark.parametrize("key", ["../escape", "a/b", "", ".hidden", "sp ace"])
def test_point_store_rejects_unsafe_keys(tmp_path, key):
    with pytest.raises(ValueError, match="point key"):
        PointStore(tmp_path).save(key, {})


# --- prepare_out_dir ----------------------------------------------------------------------
def test_prepare_out_dir_creates(tmp_path):
    out = tmp_path / "results" / "p"
    assert prepare_out_dir(out, resume=False, overwrite=False) is None
    assert out.is_dir()


def test_prepare_out_dir_never_overwrites_silently(tmp_path, capsys):
    out = tmp_path / "p"
    out.mkdir()
    write_text_atomic(out / "notes.txt", "the user's")           # there before the run
    before = io.snapshot(out)
    write_json_atomic(out / "solution.json", {"run": 1})
    write_text_atomic(out / "fig11.pdf", "figure 1")
    PointStore(out).save("a", {"run": 1})
    assert io.write_manifest(out, before) == ["fig11.pdf", "points", "solution.json"]

    moved = prepare_out_dir(out, resume=False, overwrite=False)
    assert moved is not None and moved.parent == out / "previous"
    assert read_json(moved / "solution.json") == {"run": 1}
    assert (moved / "fig11.pdf").read_text() == "figure 1"
    assert PointStore(moved).done_keys() == {"a"}
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt", "previous"]
    note = capsys.readouterr().err
    assert str(moved) in note and note.count("\n") == 1

    write_json_atomic(out / "solution.json", {"run": 2})  # second rerun, same second
    moved2 = prepare_out_dir(out, resume=False, overwrite=False)
    assert moved2 != moved and read_json(moved2 / "solution.json") == {"run": 2}
    assert read_json(moved / "solution.json") == {"run": 1}  # history kept


def test_without_a_manifest_only_known_outputs_move(tmp_path):
    """A folder written before manifests existed: hexopt's known file names move, the rest
    (here a .git and a problem file) stays."""
    out = tmp_path / "p"
    write_json_atomic(out / "solution.json", {"run": 1})
    write_text_atomic(out / "schedules.csv", "t_s\n")
    write_text_atomic(out / ".git" / "HEAD", "ref")
    write_text_atomic(out / "mine.yaml", "name: mine")
    moved = prepare_out_dir(out, resume=False, overwrite=False)
    assert sorted(p.name for p in moved.iterdir()) == ["schedules.csv", "solution.json"]
    assert sorted(p.name for p in out.iterdir()) == [".git", "mine.yaml", "previous"]


def test_prepare_out_dir_interrupted_sweep_is_kept(tmp_path):
    out = tmp_path / "p"
    PointStore(out).save("a", {})
    moved = prepare_out_dir(out, resume=False, overwrite=False)  # no --resume: keep it aside
    assert PointStore(moved).done_keys() == {"a"}


def test_prepare_out_dir_resume_keeps_everything(tmp_path):
    out = tmp_path / "p"
    write_json_atomic(out / "solution.json", {"run": 1})
    PointStore(out).save("a", {})
    assert prepare_out_dir(out, resume=True, overwrite=False) is None
    assert PointStore(out).done_keys() == {"a"} and (out / "solution.json").exists()


def test_prepare_out_dir_overwrite_drops_old_points(tmp_path):
    out = tmp_path / "p"
    write_json_atomic(out / "solution.json", {"run": 1})
    PointStore(out).save("a", {})
    assert prepare_out_dir(out, resume=False, overwrite=True) is None
    assert PointStore(out).done_keys() == set()
    assert not (out / "previous").exists()


def test_prepare_out_dir_bad_arguments(tmp_path):
    with pytest.raises(ValueError):
        prepare_out_dir(tmp_path, resume=True, overwrite=True)
    (tmp_path / "file").write_text("x")
    with pytest.raises(NotADirectoryError):
        prepare_out_dir(tmp_path / "file", resume=False, overwrite=False)


# --- schedules --------------------------------------------------------------------------
def _table(n=5):
    t = np.linspace(0.0, 0.1, n)
    table = {"t_s": t}
    for i in range(1, 7):
        table[f"l{i}_m"] = 0.01 * i + t
        table[f"d{i}_m"] = -0.001 * i + 0 * t
    table["l4_m"][:2] = np.nan  # leg 4 swings at first
    table["d4_m"][:2] = np.nan
    return table


def test_write_schedules(tmp_path):
    table = _table()
    meta = {"stride_period_s": 0.1, "k_N_per_m": 1.0, "feet_m": np.zeros((6, 2))}
    paths = write_schedules(tmp_path, table, meta)
    lines = paths["csv"].read_text().splitlines()
    assert lines[0] == "t_s,l1_m,l2_m,l3_m,l4_m,l5_m,l6_m,d1_m,d2_m,d3_m,d4_m,d5_m,d6_m"
    assert lines[1].split(",")[4] == "" and lines[1].split(",")[10] == ""  # swinging leg
    back, meta_back = read_schedules(tmp_path)
    for c in SCHEDULE_COLUMNS:
        np.testing.assert_array_equal(back[c], table[c])  # exact, NaN included
    assert meta_back["columns"] == list(SCHEDULE_COLUMNS)
    assert meta_back["stride_period_s"] == 0.1
    mat = loadmat(paths["mat"])
    np.testing.assert_array_equal(mat["l1_m"].ravel(), table["l1_m"])
    assert json.loads(str(mat["metadata_json"][0]))["k_N_per_m"] == 1.0
    assert math.isnan(mat["l4_m"].ravel()[0])


def test_write_schedules_checks_columns(tmp_path):
    table = _table()
    del table["d6_m"]
    with pytest.raises(ValueError, match="d6_m"):
        write_schedules(tmp_path, table, {})
    table = _table()
    table["t_s"] = table["t_s"][:-1]
    with pytest.raises(ValueError, match="one length"):
        write_schedules(tmp_path, table, {})


# -- the MAT-file writer, read back by scipy.io.loadmat beside scipy.io.savemat's file -------

_names = st.from_regex(r"[A-Za-z][A-Za-z0-9_]{0,62}", fullmatch=True)
_rows = st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), max_size=40).map(
    lambda v: np.array(v, float))
# printable ASCII, as JSON writes it (numpy strips trailing NULs from the savemat side)
_texts = st.text(st.characters(min_codepoint=0x20, max_codepoint=0x7E), max_size=60)


@settings(max_examples=60, deadline=None)
@given(st.dictionaries(_names, st.one_of(_rows, _texts), min_size=1, max_size=6))
def test_write_mat_reads_back_as_savemat_s_file(variables):
    import io as _io

    from scipy.io import savemat, whosmat

    from hexopt.results.matfile import write_mat
    ours, theirs = _io.BytesIO(), _io.BytesIO()
    write_mat(ours, variables)
    savemat(theirs, variables)
    for buf in (ours, theirs):
        buf.seek(0)
    assert whosmat(ours) == whosmat(theirs)  # names, shapes and classes
    ours.seek(0)
    a, b = loadmat(ours), loadmat(theirs)
    for name, value in variables.items():
        assert a[name].dtype == b[name].dtype and a[name].shape == b[name].shape
        if isinstance(value, str):
            assert (a[name] == b[name]).all()
        else:  # the same doubles, bit for bit (NaN and signed zeros included)
            assert a[name].tobytes() == b[name].tobytes()


def test_write_mat_refuses_what_matlab_cannot_read():
    import io as _io

    from hexopt.results.matfile import write_mat
    for bad in ("1x", "a-b", "x" * 64, "é"):
        with pytest.raises(ValueError, match="MATLAB variable name"):
            write_mat(_io.BytesIO(), {bad: np.zeros(2)})
    with pytest.raises(ValueError, match="1-D"):
        write_mat(_io.BytesIO(), {"m": np.zeros((2, 2))})
    with pytest.raises(ValueError, match="ASCII"):
        write_mat(_io.BytesIO(), {"s": "caf\u00e9"})
