"""The report's table model: one pandas DataFrame of values, rendered to Markdown and to CSV.

A table's `frame` holds one row per table row and one column per CSV column, each value in its unit
(metrics in percent, times in ms, sizes in pixels, seeds and run ids as lists). The CSV is the frame
with four decimals (`csv_formats` overrides a column's format); the Markdown view is a list of
`Column`s, each turning a frame row into one cell of a padded GitHub table (mean ± std, intervals,
"n/a" for a missing value; a `|` in a cell escaped, line breaks as spaces). Output is byte-stable: fixed
float formats, rows in the order given.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import pandas as pd

Record = Mapping[str, Any]  # one frame row, column name -> value

# --- cell formats ------------------------------------------------------------------------------------


def finite(value: Any) -> bool:
    return isinstance(value, int | float) and math.isfinite(value)


def num(value: Any, fmt: str = ".2f") -> str:
    """A number in a fixed format; anything missing or not a finite number -> n/a."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        return "n/a"
    return format(v, fmt) if math.isfinite(v) else "n/a"


def to_float(value: Any) -> float:
    """A bench or metric value as float (NaN when missing or not a number)."""
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def mean_std_text(mean: float, std: float) -> str:
    """'88.35' for one seed (no std), '88.35 ± 0.12' for several, 'n/a' for none."""
    if not finite(mean):
        return "n/a"
    return num(mean) if not finite(std) else f"{num(mean)} ± {num(std)}"


def interval_text(low: float, high: float) -> str:
    return f"{num(low)}–{num(high)}" if finite(low) else "n/a"


def csv_cell(value: Any, fmt: str = ".4f") -> str:
    """A frame value as CSV text: floats in `fmt`, missing values empty, lists space-separated."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return ""
    if isinstance(value, float):
        return format(value, fmt)
    if isinstance(value, list | tuple):
        return " ".join(map(str, value))
    return str(value)


# --- Markdown columns --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Column:
    """One Markdown column: its title, its cell for a frame row, and its alignment."""

    title: str
    cell: Callable[[Record], str]
    left: bool = False  # words are left-aligned, numbers right-aligned


def text_column(title: str, key: str) -> Column:
    return Column(title, lambda r: "n/a" if r[key] is None else str(r[key]), left=True)


def number_column(title: str, key: str, fmt: str = ".2f") -> Column:
    return Column(title, lambda r: num(r[key], fmt))


def mean_std_column(title: str, key: str) -> Column:
    """The cell of frame columns `<key>_mean` and `<key>_std`."""
    return Column(title, lambda r: mean_std_text(r[f"{key}_mean"], r[f"{key}_std"]))


def markdown_cell(value: Any) -> str:
    """A value as the text of one Markdown cell: a `|` escaped, so it cannot end the cell early, and line
    breaks turned into spaces, so it cannot end the row (labels come from sweep files and configs)."""
    text = str(value).replace("\r\n", " ").replace("\n", " ").replace("\r", " ")
    return text.replace("|", "\\|")


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]], left: Sequence[int] = (0,)) -> str:
    """A padded GitHub Markdown table: the `left` columns are left-aligned, the others right-aligned."""
    header = [markdown_cell(h) for h in header]
    rows = [[markdown_cell(c) for c in r] for r in rows]
    widths = [max([len(str(h)), 3, *(len(str(r[i])) for r in rows)]) for i, h in enumerate(header)]

    def line(cells: Sequence[str]) -> str:
        out = [
            str(c).ljust(w) if i in left else str(c).rjust(w)
            for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        ]
        return "| " + " | ".join(out) + " |"

    rule = ["-" * w if i in left else "-" * (w - 1) + ":" for i, w in enumerate(widths)]
    return "\n".join([line(header), "| " + " | ".join(rule) + " |", *(line(r) for r in rows)]) + "\n"


# --- the table ---------------------------------------------------------------------------------------


@dataclass
class Table:
    """One report table: title, header lines, the frame, its Markdown columns, notes and published block."""

    name: str
    title: str
    header: list[str]
    frame: pd.DataFrame
    columns: list[Column] = field(default_factory=list)
    csv_formats: dict[str, str] = field(default_factory=dict)  # float format per CSV column
    notes: list[str] = field(default_factory=list)
    published: list[str] = field(default_factory=list)
    empty_text: str | None = None  # shown instead of the Markdown table

    @classmethod
    def of(
        cls,
        name: str,
        title: str,
        header: list[str],
        names: Sequence[str],
        records: Sequence[Record],
        **kwargs: Any,
    ) -> Table:
        """A table whose frame has the columns `names` (in CSV order) and one row per record."""
        unknown = {k for r in records for k in r} - set(names)
        if unknown:
            raise ValueError(f"table {name}: values for columns it does not list: {sorted(unknown)}")
        # object dtype keeps each value as given (ints stay ints next to a missing value).
        frame = pd.DataFrame(list(records), columns=list(names), dtype=object)
        return cls(name, title, header, frame, **kwargs)

    def add_column(
        self, name: str, values: Sequence[Any], column: Column, csv_format: str | None = None
    ) -> None:
        """Append a frame column (one value per row) and its Markdown column."""
        self.add_values(name, values, csv_format)
        self.columns.append(column)

    def add_values(self, name: str, values: Sequence[Any], csv_format: str | None = None) -> None:
        """Append a frame column (one value per row) that is in the CSV only, or that Markdown columns
        added separately read."""
        self.frame[name] = pd.Series(list(values), index=self.frame.index, dtype=object)
        if csv_format:
            self.csv_formats[name] = csv_format

    @property
    def methods(self) -> list[str]:
        return [str(m) for m in self.frame["method"]]

    def markdown(self) -> str:
        parts = [f"# {self.title}\n", "\n".join(self.header) + "\n"]
        if self.empty_text:
            parts.append(self.empty_text + "\n")
        else:
            records = self.frame.to_dict("records")
            rows = [[c.cell(r) for c in self.columns] for r in records]
            left = [i for i, c in enumerate(self.columns) if c.left]
            parts.append(markdown_table([c.title for c in self.columns], rows, left))
        if self.notes:
            parts.append("\n".join(self.notes) + "\n")
        if self.published:
            parts.append("\n".join(self.published) + "\n")
        return "\n".join(parts)

    def csv(self) -> str:
        text = pd.DataFrame(
            {
                c: [csv_cell(v, self.csv_formats.get(c, ".4f")) for v in self.frame[c]]
                for c in self.frame.columns
            },
            columns=self.frame.columns,
        )
        return text.to_csv(index=False, lineterminator="\n")
