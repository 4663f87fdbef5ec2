"""CSV that a spreadsheet opens as data, never as formulas (`viac-bench results`, `leaderboard --format csv`).

A spreadsheet runs a cell that starts with `=`, `+`, `-` or `@` (and, in some, a tab or a carriage return)
as a formula, so a crafted agent, task or error text in the store could run one when an export is opened.
As CSV libraries for spreadsheets do (OWASP's "CSV injection" advice), such a text cell is prefixed with a
single quote, which the spreadsheet shows as text. Numbers stay numbers: a number (an int or a float, or
text that is one, such as "-151.6") is never changed.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable, Mapping, Sequence
from typing import IO, Any

#: What makes a spreadsheet read a cell as a formula.
FORMULA_START = ("=", "+", "-", "@", "\t", "\r")


def safe_cell(value: Any) -> Any:
    """`value` as a CSV cell a spreadsheet shows as it is."""
    if not isinstance(value, str) or not value.startswith(FORMULA_START):
        return value
    try:
        float(value)
    except ValueError:
        return "'" + value
    return value  # text that is a number ("-3.5", "-inf"): a number to the spreadsheet too


def write_rows(stream: IO[str], fields: Sequence[str], rows: Iterable[Mapping[str, Any]]) -> None:
    """A header and `rows` (missing fields empty, None empty) as CSV with every cell `safe_cell`."""
    writer = csv.DictWriter(stream, fieldnames=list(fields), lineterminator="\n")
    # csv quotes a cell only for the line terminator's own characters: a bare CR in a cell would end the
    # row for every reader that takes CR as a line end (spreadsheets, Python's csv). Such a row is quoted
    # whole; quotes are CSV syntax, so its numbers still read as numbers.
    quoted = csv.DictWriter(stream, fieldnames=list(fields), lineterminator="\n", quoting=csv.QUOTE_ALL)
    writer.writeheader()
    for row in rows:
        cells = {k: "" if v is None else safe_cell(v) for k, v in row.items()}
        has_cr = any(isinstance(v, str) and "\r" in v for v in cells.values())
        (quoted if has_cr else writer).writerow(cells)
