"""One helper for the hand-made markdown tables of the reports (GitHub-flavoured pipe tables).

Pure Python, imports nothing of the package, so that every report module (tables, claims, the
risk and premise reports, the benchmarks) can build its tables the same way.
"""

from __future__ import annotations

from typing import Any, Iterable, Sequence

_RULES = {"l": "---", "r": "---:", "c": ":---:"}


def markdown_table(header: Sequence[Any], rows: Iterable[Sequence[Any]], align: str = "") -> list[str]:
    """A markdown table as lines: ``| h1 | h2 |``, the separator ``|---|---:|``, one line per row.

    Cells are written with ``str`` as they are (format numbers before), separated by ``" | "``.

    Args:
      header: the column headings, [C].
      rows: each row's cells, [C] each.
      align: one letter per column, ``l`` (left, ``---``), ``r`` (right, ``---:``) or ``c``
        (centred, ``:---:``); a single letter applies to every column; ``""`` (the default):
        the first column left (the row names), the others right (the numbers).

    Returns:
      The lines, without newlines: ``["| a | b |", "|---|---:|", "| x | 1 |"]``; join them with
      ``"\\n"``.

    Raises:
      ValueError: a row with another number of cells than ``header``, or ``align`` of another
        length than 1 or C, or a letter other than l, r, c.
    """
    n = len(header)
    align = align or "l" + "r" * (n - 1)
    if len(align) == 1:
        align *= n
    if len(align) != n or set(align) - set(_RULES):
        raise ValueError(f"align must be one of l, r, c per column ({n}) or one for all, got {align!r}")
    lines = [_line(header), "|" + "|".join(_RULES[a] for a in align) + "|"]
    for i, row in enumerate(rows):
        if len(row) != n:
            raise ValueError(f"row {i} has {len(row)} cells, the header {n}")
        lines.append(_line(row))
    return lines


def _line(cells: Sequence[Any]) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


__all__ = ["markdown_table"]
