"""The results store: one SQLite file holding every finished run of one or more sweeps.

Each :class:`~relest_opt.core.record.Record` (from :mod:`relest_opt.bench.runner`) is written and
committed the moment its run ends, so killing a sweep, even with SIGKILL, loses no finished run; a
second ``relest-opt bench`` skips the keys already stored. The file identifies itself (a ``meta``
table with the format name and version): a file that is not SQLite, or a SQLite database of
something else, is refused with :class:`InvalidStore` and never written to.
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from relest_opt.core.errors import RelestError
from relest_opt.core.record import Record, json_default

FORMAT = "relest-opt results"
VERSION = "1"
COLUMNS = (
    "key",
    "sweep",
    "family",
    "size",
    "n",
    "seed",
    "label",
    "solver",
    "status",
    "success",
    "build_time",
    "solve_time",
    "residual",
    "agree",
    "finished_at",
)
SQLITE_MAGIC = b"SQLite format 3\x00"


class InvalidStore(RelestError, ValueError):
    """The results file is not a relest-opt results store (or is damaged)."""


class ResultStore:
    """Open (or create) the results store at ``path``.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> store = ResultStore(pathlib.Path(tempfile.mkdtemp()) / "results.sqlite")
    >>> len(store)
    0
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        existed = self.path.exists()
        if existed:
            _check_header(self.path)
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._db = sqlite3.connect(self.path)
            if existed:
                self._check_meta()
            else:
                self._create()
        except sqlite3.DatabaseError as exc:
            raise InvalidStore(
                f"{self.path} is damaged or not a results store ({exc}); pass another --store "
                "path, or move this file away if it is yours"
            ) from None

    def _create(self) -> None:
        with self._db:
            self._db.execute("CREATE TABLE meta (name TEXT PRIMARY KEY, value TEXT)")
            self._db.executemany(
                "INSERT INTO meta VALUES (?, ?)", [("format", FORMAT), ("version", VERSION)]
            )
            columns = ", ".join(f"{c} {'TEXT PRIMARY KEY' if c == 'key' else ''}" for c in COLUMNS)
            self._db.execute(f"CREATE TABLE runs ({columns}, record TEXT NOT NULL)")
            self._db.execute("CREATE TABLE measurements (title TEXT PRIMARY KEY, record TEXT)")

    def _check_meta(self) -> None:
        try:
            meta = dict(self._db.execute("SELECT name, value FROM meta"))
            self._db.execute("SELECT key, record FROM runs LIMIT 1").fetchall()
            self._db.execute("SELECT title, record FROM measurements LIMIT 1").fetchall()
        except sqlite3.DatabaseError:
            meta = {}
        if meta.get("format") != FORMAT:
            raise InvalidStore(
                f"{self.path} is an SQLite database but not a relest-opt results store; it was "
                "left untouched: pass another --store path"
            )
        if meta.get("version") != VERSION:
            raise InvalidStore(
                f"{self.path} is a results store of format version {meta.get('version')}, this "
                f"relest-opt reads version {VERSION}; use a new --store path"
            )

    def add(self, record: Record) -> None:
        """Write one finished run and commit at once (replacing an earlier run of its key)."""
        row = [_column(getattr(record, c)) for c in COLUMNS]
        text = json.dumps(record.as_dict(), sort_keys=True, default=json_default)
        with self._db:
            self._db.execute(
                f"INSERT OR REPLACE INTO runs VALUES ({', '.join('?' * (len(COLUMNS) + 1))})",
                [*row, text],
            )

    def add_measurement(self, measurement: Mapping[str, Any]) -> None:
        """Store one side-by-side speed measurement (``relest-opt speed``), by its title."""
        text = json.dumps(dict(measurement), sort_keys=True, default=str)
        with self._db:
            self._db.execute(
                "INSERT OR REPLACE INTO measurements VALUES (?, ?)", (measurement["title"], text)
            )

    def measurements(self) -> list[dict[str, Any]]:
        rows = self._db.execute("SELECT record FROM measurements ORDER BY rowid")
        return [json.loads(text) for (text,) in rows]

    def keys(self) -> set[str]:
        return {key for (key,) in self._db.execute("SELECT key FROM runs")}

    def records(self, sweep: str | None = None) -> list[Record]:
        """Every stored record (of one sweep when given), in the order they finished."""
        query, args = "SELECT record FROM runs", ()
        if sweep is not None:
            query, args = query + " WHERE sweep = ?", (sweep,)
        rows = self._db.execute(query + " ORDER BY rowid", args)
        return [Record.from_dict(json.loads(text)) for (text,) in rows]

    def __len__(self) -> int:
        return int(self._db.execute("SELECT COUNT(*) FROM runs").fetchone()[0])

    def __iter__(self) -> Iterator[Record]:
        return iter(self.records())

    def close(self) -> None:
        self._db.close()


def _column(value: Any) -> Any:
    if isinstance(value, bool):
        return int(value)
    return value if isinstance(value, (int, float, str)) or value is None else str(value)


def _check_header(path: Path) -> None:
    if path.is_dir():
        raise InvalidStore(f"{path} is a directory; pass a file path for the results store")
    with path.open("rb") as handle:
        head = handle.read(len(SQLITE_MAGIC))
    if head and head != SQLITE_MAGIC:
        raise InvalidStore(
            f"{path} is not an SQLite results store (it starts with {head[:8]!r}); it was left "
            "untouched: pass another --store path"
        )
    if not head:
        raise InvalidStore(f"{path} is empty, not a results store; remove it or pass another path")
