"""Plain-text tables and matrices for the CLI's readable output (deterministic)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["table", "matrix", "num", "heading"]


def num(value: float, fmt: str = ".6g") -> str:
    """A number for a table; ``-0`` prints as ``0``."""
    if abs(value) < 1e-12:  # display only: rounding residue such as -3.9e-19 prints as 0
        value = 0.0
    return format(float(value), fmt)


def heading(text: str) -> str:
    return f"{text}\n{'-' * len(text)}"


def table(headers: Sequence[str], rows: Sequence[Sequence[str]], *, align: str | None = None
          ) -> str:
    """A left/right aligned text table; ``align`` is one char per column ('l' or 'r')."""
    cols = len(headers)
    align = align or "l" + "r" * (cols - 1)
    widths = [max(len(str(h)), *(len(str(r[i])) for r in rows)) if rows else len(str(h))
              for i, h in enumerate(headers)]

    def line(cells: Sequence[str]) -> str:
        out = []
        for i, c in enumerate(cells):
            c = str(c)
            out.append(c.ljust(widths[i]) if align[i] == "l" else c.rjust(widths[i]))
        return "  ".join(out).rstrip()

    sep = "  ".join("-" * w for w in widths)
    return "\n".join([line(headers), sep, *(line(r) for r in rows)])


def matrix(name: str, m: np.ndarray, *, fmt: str = ".6g", unit: str = "") -> str:
    """``name = [[...]]`` laid out row by row with aligned columns."""
    m = np.atleast_2d(np.asarray(m, dtype=float))
    cells = [[num(v, fmt) for v in row] for row in m]
    width = max(len(c) for row in cells for c in row)
    label = f"{name}" + (f" [{unit}]" if unit else "")
    rows = ["  [" + "  ".join(c.rjust(width) for c in row) + "]" for row in cells]
    return label + " =\n" + "\n".join(rows)
