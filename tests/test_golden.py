"""Today's outputs against the golden files frozen before the core redesign (issue 11).

Runs the quick cases of tests/golden/golden.py (the preferred gait, the two Sect. 4.3 design
optima, the upright posture, and protocol I at five speeds with its pitchfork and circling
families) as whole ``hexopt`` commands and compares every number with the rules stated in
that module (1e-9 relative).  The full comparison, every problem file and the region and
Sect. 4.3 studies, is ``python tests/golden/golden.py check`` (about 8 minutes).
"""

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent / "golden"))
import golden  # noqa: E402

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("name", list(golden.QUICK))
def test_outputs_match_the_golden_files(name, tmp_path):
    cmd, out_file = golden.QUICK[name]
    doc = golden.run_case(name, cmd, out_file, tmp_path)
    res = golden.compare(json.loads(golden.golden_path(name).read_text()), doc,
                         golden.CASE_LOOSE.get(name))
    assert res["n_numbers"] > 50
    assert not res["failures"], "\n".join(map(str, res["failures"][:20]))


def test_the_comparison_fails_on_a_changed_number():
    """The rules can fail: a moved eigenvalue and a dropped gait are both caught."""
    doc = json.loads(golden.golden_path("preferred").read_text())
    moved = json.loads(json.dumps(doc))
    moved["gaits"][0]["eigenvalues"][1][0] *= 1 + 1e-7
    assert any("eigenvalues" in f[0] for f in golden.compare(doc, moved)["failures"])
    noisy = json.loads(json.dumps(doc))
    noisy["gaits"][0]["verification"]["jacobian_fd_error"] += 1e-7   # beyond its 1e-8
    assert any("jacobian_fd_error" in f[0] for f in golden.compare(doc, noisy)["failures"])
    dropped = json.loads(json.dumps(doc))
    dropped["gaits"] = []
    assert golden.compare(doc, dropped)["failures"][0][3] == "length"
    same = json.loads(json.dumps(doc))
    same["gaits"][0]["solver"]["time_s"] = 123.0        # a time is not an answer
    same["schema_version"] = 2                          # an added key is allowed
    assert not golden.compare(doc, same)["failures"]


def test_a_cases_own_exceptions_still_fail():
    """max_margin's looser eigenvalue rule (1e-5) catches a cluster moved by 1e-4, and its
    feet stay held to 1e-9."""
    doc = json.loads(golden.golden_path("max_margin").read_text())
    loose = golden.CASE_LOOSE["max_margin"]
    moved = json.loads(json.dumps(doc))
    moved["optimum"]["recheck"][0]["spectral_radius"] *= 1 + 1e-4
    assert any("spectral_radius" in f[0] for f in golden.compare(doc, moved, loose)["failures"])
    within = json.loads(json.dumps(doc))
    within["optimum"]["recheck"][0]["spectral_radius"] *= 1 + 1e-6
    assert not golden.compare(doc, within, loose)["failures"]
    feet = json.loads(json.dumps(doc))
    feet["optimum"]["variables"][0]["value"] *= 1 + 1e-8
    assert any("variables" in f[0] for f in golden.compare(doc, feet, loose)["failures"])
