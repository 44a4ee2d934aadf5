"""Checks on a maze map given as rows of text, importable without torch (the config checks run them
before anything heavy is imported; ``grid_maze.parse_maze`` runs them too)."""

from __future__ import annotations

from collections.abc import Sequence


def check_rows(rows: Sequence, what: str = "maze map", connected: bool = False) -> None:
    """Raise ``ValueError`` unless ``rows`` are equally long strings of '0' / '.' (free) and '1' / '#'
    (wall) with a free cell; with ``connected``, also unless every free cell can reach every other
    (4-neighbour moves): pairs across the parts could never be reached."""
    if isinstance(rows, str) or not isinstance(rows, Sequence):
        raise ValueError(f"{what} must be a list of rows, e.g. [\"0010\", \"0000\"]")
    if len(rows) == 0:
        raise ValueError(f"{what} is empty: give at least one row of '0' (free) / '1' (wall)")
    for r, row in enumerate(rows):
        if not isinstance(row, str):
            raise ValueError(f"{what} row {r} is {row!r}, not a string: quote every row (\"0101\"; unquoted, "
                             "YAML / Hydra read 0101 as a number)")
        if len(row) != len(rows[0]):
            raise ValueError(f"{what} row {r} has {len(row)} cells, row 0 has {len(rows[0])}: all rows must be equally long")
        bad = sorted(set(row) - set("01#."))
        if bad:
            raise ValueError(f"{what} row {r} has characters {bad}; use '0' or '.' (free), '1' or '#' (wall)")
    free = {(r, c) for r, row in enumerate(rows) for c, ch in enumerate(row) if ch in "0."}
    if not free:
        raise ValueError(f"{what} has no free cell")
    if not connected:
        return
    seen, todo = set(), [min(free)]
    while todo:
        cell = todo.pop()
        if cell in seen:
            continue
        seen.add(cell)
        r, c = cell
        todo += [n for n in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)) if n in free and n not in seen]
    cut = sorted(free - seen)
    if cut:
        raise ValueError(f"{what}'s free space is not connected: cell (row, col) {cut[0]} cannot be reached from "
                         f"{min(free)} ({len(cut)} of {len(free)} free cells are cut off): open a door or fill the cut-off part with '1'")
