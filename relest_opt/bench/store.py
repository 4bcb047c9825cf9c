"""The results store: one SQLite file holding every finished run of one or more sweeps.

Each :class:`~relest_opt.core.record.Record` (from :mod:`relest_opt.bench.runner`) is written and
committed the moment its run ends, so killing a sweep, even with SIGKILL, loses no finished run; a
second ``relest-opt bench`` skips the keys already stored. The file identifies itself (a ``meta``
table with the format name and version): a file that is not SQLite, or a SQLite database of
something else, is refused with :class:`InvalidStore` and never written to.
"""

from __future__ import annotations

import json
import os
import sqlite3
import time
import urllib.parse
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
        self.path = Path(path)  # a plain file path, never an SQLite URI or ':memory:'
        self.unreadable = 0  # records the last records() call could not read
        if not self.path.exists():
            self._create_atomically()
        _check_header(self.path)
        try:
            self._db = _connect(self.path)
            self._check_meta()
        except sqlite3.DatabaseError as exc:
            raise InvalidStore(
                f"{self.path} is damaged or not a results store ({exc}); pass another --store "
                "path, or move this file away if it is yours"
            ) from None

    def _create_atomically(self) -> None:
        """Build the whole schema in a private file, then link it into place: a store is
        either absent or complete, whenever the process is killed, and two benches that
        create the same store at once end with one store (the second opens the first's)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        partial = self.path.with_name(f".{self.path.name}.creating-{os.getpid()}")
        try:
            db = _connect(partial)
            try:
                _create_schema(db)
            finally:
                db.close()
            os.link(partial, self.path)
        except FileExistsError:
            pass  # another process created it first: use that one
        finally:
            partial.unlink(missing_ok=True)

    def _check_meta(self) -> None:
        try:
            verdict = self._db.execute("PRAGMA quick_check").fetchall()
        except sqlite3.DatabaseError as exc:
            verdict = [(str(exc),)]
        if verdict != [("ok",)]:
            raise InvalidStore(
                f"{self.path} is damaged (SQLite's quick_check: {verdict[0][0]}); it was left "
                "untouched: copy what is readable with `sqlite3 FILE .recover`, or pass "
                "another --store path"
            )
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
        """Write one finished run and commit at once (replacing an earlier run of its key).

        A store locked by another process is waited for (``LOCK_WAIT`` seconds a try, retried
        until ``LOCK_PATIENCE``): a finished run is not given up for a busy file.
        """
        row = [_column(getattr(record, c)) for c in COLUMNS]
        text = json.dumps(record.as_dict(), sort_keys=True, default=json_default)
        insert = f"INSERT OR REPLACE INTO runs VALUES ({', '.join('?' * (len(COLUMNS) + 1))})"
        self._write(insert, [*row, text])

    def _write(self, statement: str, arguments: list[Any] | tuple[Any, ...]) -> None:
        deadline = time.monotonic() + LOCK_PATIENCE
        while True:
            try:
                with self._db:
                    self._db.execute(statement, arguments)
                return
            except sqlite3.OperationalError as exc:
                if "locked" not in str(exc) and "busy" not in str(exc):
                    raise
                if time.monotonic() > deadline:
                    raise InvalidStore(
                        f"{self.path} stayed locked by another process for {LOCK_PATIENCE:g} "
                        "s; the run's record could not be written"
                    ) from None
                time.sleep(0.2)

    def add_measurement(self, measurement: Mapping[str, Any]) -> None:
        """Store one side-by-side speed measurement (``relest-opt speed``), by its title."""
        text = json.dumps(dict(measurement), sort_keys=True, default=str)
        self._write(
            "INSERT OR REPLACE INTO measurements VALUES (?, ?)", (measurement["title"], text)
        )

    def measurements(self) -> list[dict[str, Any]]:
        rows = self._db.execute("SELECT record FROM measurements ORDER BY rowid")
        return [json.loads(text) for (text,) in rows]

    def keys(self) -> set[str]:
        """The keys of the runs stored readably: a run whose record cannot be read counts as
        not done, so a resumed sweep redoes it."""
        rows = self._db.execute("SELECT key, record FROM runs")
        return {key for key, text in rows if _parse(text) is not None}

    def records(self, sweep: str | None = None) -> list[Record]:
        """Every readable record (of one sweep when given), in the order they finished;
        :attr:`unreadable` counts the ones skipped."""
        query, args = "SELECT record FROM runs", ()
        if sweep is not None:
            query, args = query + " WHERE sweep = ?", (sweep,)
        parsed = [_parse(text) for (text,) in self._db.execute(query + " ORDER BY rowid", args)]
        self.unreadable = sum(record is None for record in parsed)
        return [record for record in parsed if record is not None]

    def __len__(self) -> int:
        return int(self._db.execute("SELECT COUNT(*) FROM runs").fetchone()[0])

    def __iter__(self) -> Iterator[Record]:
        return iter(self.records())

    def close(self) -> None:
        self._db.close()


LOCK_WAIT = 5.0  # seconds SQLite waits for a lock, each try
LOCK_PATIENCE = 600.0  # seconds before a locked store is reported instead of written


def _connect(path: Path) -> sqlite3.Connection:
    """An SQLite connection to the file at ``path`` taken literally (no URI, no ':memory:')."""
    uri = "file:" + urllib.parse.quote(str(path.resolve())) + "?mode=rwc"
    return sqlite3.connect(uri, uri=True, timeout=LOCK_WAIT)


def _create_schema(db: sqlite3.Connection) -> None:
    columns = ", ".join(f"{c} {'TEXT PRIMARY KEY' if c == 'key' else ''}" for c in COLUMNS)
    db.executescript(
        "BEGIN;"
        "CREATE TABLE meta (name TEXT PRIMARY KEY, value TEXT);"
        f"INSERT INTO meta VALUES ('format', '{FORMAT}'), ('version', '{VERSION}');"
        f"CREATE TABLE runs ({columns}, record TEXT NOT NULL);"
        "CREATE TABLE measurements (title TEXT PRIMARY KEY, record TEXT);"
        "COMMIT;"
    )


def _parse(text: Any) -> Record | None:
    """A stored record, or None when its text is not one (a damaged row)."""
    try:
        data = json.loads(text)
        return Record.from_dict(data) if isinstance(data, dict) and "solver" in data else None
    except (TypeError, ValueError):
        return None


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
