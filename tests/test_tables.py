"""Every row of the gait table says what it is (issue 14: the circling rows had no label).

The tables are printed from the golden solution documents, real ``solution.json`` files.
"""

import io
import json
from pathlib import Path

from hexopt.cli import print_gait_table

GOLDEN = Path(__file__).parent / "golden"


def table_rows(doc):
    out = io.StringIO()
    print_gait_table(doc, out)
    lines = out.getvalue().splitlines()
    return lines[0], lines[1:1 + len(doc["gaits"])]


def test_every_row_of_protocol_4_is_labelled_straight_or_circling_with_its_turn():
    doc = json.loads((GOLDEN / "protocol4.json").read_text())
    header, rows = table_rows(doc)
    assert header.split()[0] == "gait"
    turns = {"circling left": 0, "circling right": 0}
    for g, row in zip(doc["gaits"], rows):
        if g["symmetric"]:
            assert row.startswith("straight ")
        else:  # counter-clockwise heading change per stride: a left turn
            label = "circling left" if g["delta_theta_per_stride"] > 0 else "circling right"
            assert row.startswith(label + " ")
            turns[label] += 1
    assert turns["circling left"] > 0 and turns["circling left"] == turns["circling right"]
