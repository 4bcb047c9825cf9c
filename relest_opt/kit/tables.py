"""Plain aligned text tables for the terminal."""

from __future__ import annotations

from collections.abc import Sequence


def format_table(headers: Sequence[str], rows: Sequence[Sequence[object]], digits: int = 3) -> str:
    """Columns padded to their widest cell; numbers right-aligned, text left-aligned.

    Floats show ``digits`` significant digits.
    """
    cells = [[str(h) for h in headers]] + [[_cell(v, digits) for v in row] for row in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(headers))]
    numeric = [all(_is_numeric(row[i]) for row in rows) and bool(rows) for i in range(len(headers))]
    lines = []
    for k, row in enumerate(cells):
        parts = [
            value.rjust(width) if numeric[i] and k > 0 else value.ljust(width)
            for i, (value, width) in enumerate(zip(row, widths, strict=True))
        ]
        lines.append("  ".join(parts).rstrip())
        if k == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _cell(value: object, digits: int) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if abs(value) >= 1e-3 or value == 0:
            return f"{value:.{digits}g}"
        return f"{value:.{digits - 1}e}"
    return str(value)


def _is_numeric(value: object) -> bool:
    return (isinstance(value, (int, float)) and not isinstance(value, bool)) or value is None
