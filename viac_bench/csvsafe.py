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
    writer.writeheader()
    for row in rows:
        writer.writerow({k: "" if v is None else safe_cell(v) for k, v in row.items()})
