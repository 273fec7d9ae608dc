"""The one table printer (Markdown for reports, aligned columns for the terminal), shared by the
demo's report and `tyre fit`'s report and terminal summary. Pure standard library."""
from __future__ import annotations

import re
from typing import Sequence

_NUMBER = re.compile(r"[-+]?\**(\d|nan\b|inf\b)")


def table(header: Sequence[str], rows: Sequence[Sequence[str]], markdown: bool = True) -> str:
    """Markdown, or aligned columns under a rule of dashes; columns of numbers (most cells that are
    not "-" or "n/a" start with one) to the right, the others to the left."""
    columns = list(zip(header, *rows, strict=True))
    given = [[c for c in column[1:] if c not in ("-", "n/a")] for column in columns]
    right = [2 * sum(bool(_NUMBER.match(c)) for c in cells) > len(cells) for cells in given]
    if markdown:
        return "\n".join(["| " + " | ".join(header) + " |", "|" + "".join("---:|" if r else "---|" for r in right),
                          *("| " + " | ".join(row) + " |" for row in rows)])
    widths = [max(map(len, column)) for column in columns]

    def line(cells: Sequence[str]) -> str:
        return "  ".join(c.rjust(w) if r else c.ljust(w) for c, w, r in zip(cells, widths, right, strict=True))
    return "\n".join([line(header), "-" * len(line(header)), *map(line, rows)])
