"""Records out of a results store: CSV, JSON lines, Parquet and a DataFrame agree with the
store's own records, and a record no bench signed reads ``verified`` False."""

import csv
import json
import sqlite3
import sys

import pytest

from relest_opt.bench import export
from relest_opt.bench.store import ResultStore
from relest_opt.cli import main
from relest_opt.core.record import Record


@pytest.fixture
def store(tmp_path):
    store = ResultStore(tmp_path / "r.sqlite")
    for i, (solver, status) in enumerate([("cg", "converged"), ("pinv", "inaccurate")]):
        record = Record(solver=solver, status=status, n=10 + i, key=f"k{i}", sweep="t")
        record.update(options={"tol": 1e-8}, build_times=[0.5, 0.25], residual=1e-9 * (i + 1))
        store.add(record)
    with sqlite3.connect(store.path) as db:  # a row written around the bench: not signed
        forged = Record(solver="forged", status="converged", key="k9", sweep="t")
        db.execute(
            "INSERT INTO runs (key, sweep, solver, status, record) VALUES (?, ?, ?, ?, ?)",
            ("k9", "t", "forged", "converged", json.dumps(forged.as_dict(), sort_keys=True)),
        )
    return store


def test_csv_and_json_lines_hold_every_record_and_field(store, tmp_path, capsys):
    assert main(["export", "--store", str(store.path), "--output", str(tmp_path / "runs.csv")]) == 0
    with open(tmp_path / "runs.csv", newline="") as handle:
        table = list(csv.DictReader(handle))
    assert [row["solver"] for row in table] == ["cg", "pinv", "forged"]
    assert list(table[0]) == list(export.COLUMNS)
    assert float(table[1]["residual"]) == 2e-9 and json.loads(table[0]["build_times"]) == [
        0.5,
        0.25,
    ]
    assert [row["verified"] for row in table] == ["True", "True", "False"]
    assert main(["export", "--store", str(store.path), "--format", "jsonl"]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [line["options"] for line in lines[:2]] == [{"tol": 1e-8}] * 2


def test_parquet_and_the_dataframe_agree_with_the_store(store, tmp_path):
    pandas = pytest.importorskip("pandas")
    pytest.importorskip("pyarrow")
    frame = export.frame(store)
    assert list(frame.columns) == list(export.COLUMNS) and len(frame) == 3
    assert frame.loc[0, "options"] == {"tol": 1e-8}  # objects in the frame
    assert (
        main(["export", "--store", str(store.path), "--output", str(tmp_path / "runs.parquet")])
        == 0
    )
    back = pandas.read_parquet(tmp_path / "runs.parquet")
    assert back["status"].tolist() == ["converged", "inaccurate", "converged"]
    assert back["verified"].tolist() == [True, True, False]
    assert json.loads(back.loc[0, "options"]) == {"tol": 1e-8}  # JSON text in the file


def test_export_errors_are_one_line(store, tmp_path, capsys, monkeypatch):
    assert main(["export", "--store", str(tmp_path / "none.sqlite")]) == 2
    assert main(["export", "--store", str(store.path), "--format", "parquet"]) == 2
    assert "give --output" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "pandas", None)  # as if not installed
    assert main(["export", "--store", str(store.path), "--output", str(tmp_path / "r.parquet")])
    assert "pip install -e '.[export]'" in capsys.readouterr().err
