"""Records out of a results store: flat rows for CSV, JSON lines, Parquet or a pandas
DataFrame (what benchopt users take their results into).

One row per record, one column per :class:`~relest_opt.core.record.Record` field in the
record's own order, plus ``verified`` (whether this machine's key signed the record as it is:
:meth:`ResultStore.unverified`, ``docs/reports.md``, "Trust model"). Scalar fields stay
numbers, text or booleans (None where unset); the structured ones (``options``, ``info``,
``machine``, the per-repeat times, the load average) are JSON text in CSV and Parquet and
Python objects in the DataFrame.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import tempfile
from pathlib import Path
from typing import IO, Any

from relest_opt.bench.store import ResultStore
from relest_opt.core.errors import RelestError
from relest_opt.core.extras import need
from relest_opt.core.record import Record

FORMATS = ("csv", "jsonl", "parquet")
COLUMNS = (*(f.name for f in dataclasses.fields(Record)), "verified")


def rows(store: ResultStore, sweep: str | None = None) -> list[dict[str, Any]]:
    """One dict per readable record (of one sweep when given), in :data:`COLUMNS` order."""
    flagged = {record.key for record, _ in store.unverified(sweep)}
    found = []
    for record in store.records(sweep):
        row = record.as_dict()
        row["verified"] = record.key not in flagged
        found.append(row)
    return found


def frame(store: ResultStore, sweep: str | None = None) -> Any:
    """The records as a pandas DataFrame (``pip install pandas``)."""
    pandas = need("pandas", "export", "a DataFrame of the records")
    return pandas.DataFrame(rows(store, sweep), columns=list(COLUMNS))


def write(store: ResultStore, path: Path | None, fmt: str, sweep: str | None = None) -> int:
    """Write the records to ``path`` in ``fmt`` (:data:`FORMATS`; ``None``: CSV or JSON
    lines on standard output), whole or not at all; returns how many."""
    import sys

    from relest_opt.core.files import write_whole

    if fmt not in FORMATS:
        raise RelestError(f"export format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    found = rows(store, sweep)
    if fmt == "parquet":
        if path is None:
            raise RelestError("Parquet is binary: give --output FILE.parquet")
        need("pyarrow", "export", "Parquet output")
        table = frame(store, sweep)
        for column in table.columns:
            if table[column].map(lambda v: isinstance(v, (dict, list))).any():
                table[column] = table[column].map(_text)
        fd, temporary = tempfile.mkstemp(
            prefix=f".{path.name}.", suffix=".partial", dir=path.parent
        )
        os.close(fd)  # a new file of ours: pyarrow writes it, then it replaces path
        try:
            table.to_parquet(temporary, index=False)
            os.replace(temporary, path)
        finally:
            Path(temporary).unlink(missing_ok=True)
        return len(found)

    def fill(handle: IO[str]) -> None:
        if fmt == "jsonl":
            for row in found:
                handle.write(json.dumps(row, default=str) + "\n")
            return
        writer = csv.writer(handle)
        writer.writerow(COLUMNS)
        for row in found:
            writer.writerow([_cell(row[column]) for column in COLUMNS])

    if path is None:
        fill(sys.stdout)
    else:
        write_whole(path, fill)
    return len(found)


def _cell(value: Any) -> Any:
    """A CSV cell: structured values as JSON text, None as empty."""
    if value is None:
        return ""
    return _text(value) if isinstance(value, (dict, list, tuple)) else value


def _text(value: Any) -> Any:
    return json.dumps(value, default=str) if isinstance(value, (dict, list, tuple)) else value
