"""The markdown-table helper (rararl_jax.mdtable): header, separator by alignment, rows, and bad input."""

from __future__ import annotations

import pytest

from rararl_jax.mdtable import markdown_table


def test_default_alignment_is_names_left_numbers_right():
    assert markdown_table(["Exp", "a", "b"], [["dqn", 1, "—"], ["bsdqn", -0.5, "**2**"]]) == [
        "| Exp | a | b |", "|---|---:|---:|", "| dqn | 1 | — |", "| bsdqn | -0.5 | **2** |"]


def test_alignment_per_column_or_for_all():
    assert markdown_table(["x", "y", "z"], [], align="llr")[1] == "|---|---|---:|"
    assert markdown_table(["x", "y", "z"], [], align="l")[1] == "|---|---|---|"
    assert markdown_table(["x", "y"], [], align="c")[1] == "|:---:|:---:|"
    assert markdown_table(["only"], [["v"]]) == ["| only |", "|---|", "| v |"]
    assert markdown_table(["x", "y"], [["", ""]])[2] == "|  |  |"  # empty cells keep their two spaces


def test_bad_rows_and_alignments_are_errors():
    with pytest.raises(ValueError, match="row 1 has 1 cells, the header 2"):
        markdown_table(["x", "y"], [["a", "b"], ["c"]])
    with pytest.raises(ValueError, match="align"):
        markdown_table(["x", "y", "z"], [], align="lr")
    with pytest.raises(ValueError, match="align"):
        markdown_table(["x", "y"], [], align="lx")
