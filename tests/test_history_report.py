"""``relest-opt report --history STORE...`` (issue 31, item 7): time per solver and family
across commits, one line per machine, from tiny stores made by hand."""

import json

import numpy as np
import pytest

from relest_opt.bench.store import ResultStore
from relest_opt.cli import main
from relest_opt.core.record import Record


def _machine(commit, cpu="EPYC"):
    return {
        "python": "3.11.7", "platform": "Linux-x", "machine": "x86_64", "cpu_model": cpu,
        "cpus": 2, "memory_gib": 16.0, "threads": {"OMP_NUM_THREADS": "1"},
        "load_average": [0.5, 0.4, 0.3], "commit": commit,
        "versions": {"numpy": "2.4.6"},
    }  # fmt: skip


def _run(label, commit, host, seed, solves, when, n=100, success=True, cpu="EPYC"):
    return Record(
        solver=label, family="grid", graph=f"grid:{n}", size=n, n=n, edges=2 * n, seed=seed,
        status="converged" if success else "inaccurate", success=success, build_time=0.0,
        solve_time=float(np.median(solves)), build_times=[0.0] * len(solves),
        solve_times=list(solves), host=host, machine=_machine(commit, cpu), threads=1,
        finished_at=when, key=f"{label}-{commit}-{host}-{seed}-{n}",
    )  # fmt: skip


def _store(path, records):
    store = ResultStore(path)
    for record in records:
        store.add(record)
    store.close()
    return str(path)


def _stores(tmp_path):
    """Two stores: commit bbb (older, by its runs' times) and commit aaa, each measured on
    two machines (``fast``, ``slow``); cg 2 seeds x 3 repeats (6 values, an interval)."""
    old = [
        _run("cg", "bbb", "fast", s, [0.1 + s, 0.2 + s, 0.3 + s], "2026-01-01T10:00:00+0000")
        for s in (0, 1)
    ] + [
        _run("cg", "bbb", "slow", 0, [5.0, 6.0, 7.0], "2026-01-01T11:00:00+0100"),
        _run("pinv", "bbb", "fast", 0, [0.5], "2026-01-01T10:00:00+0000"),
    ]
    new = [
        _run("cg", "aaa", "fast", s, [0.4 + s, 0.5 + s, 0.6 + s], "2026-02-01T10:00:00+0000")
        for s in (0, 1)
    ] + [
        _run("cg", "aaa", "slow", 0, [8.0, 9.0, 10.0], "2026-02-01T10:00:00+0000"),
        _run("pinv", "aaa", "fast", 0, [0.9], "2026-02-01T10:00:00+0000", success=False),
    ]
    return _store(tmp_path / "new.sqlite", new), _store(tmp_path / "old.sqlite", old)


def test_the_history_orders_commits_by_time_and_keeps_machines_apart(tmp_path, capsys):
    new, old = _stores(tmp_path)  # given newest first: the order comes from the runs' times
    out = tmp_path / "history"
    assert main(["report", "--history", new, old, "--out", str(out), "--json"]) == 0
    done = json.loads(capsys.readouterr().out)
    assert done["records"] == 8 and len(done["written"]) == 2  # README + one figure
    text = (out / "README.md").read_text()
    table = text[text.index("## grid, n=100") :]
    assert "| solver | machine | `bbb` | `aaa` | last / first |" in table
    assert text.index("| 1 | `bbb` |") < text.index("| 2 | `aaa` |")
    # cg on fast: bbb pools 0.1, 0.2, 0.3, 1.1, 1.2, 1.3 -> median 0.7, 95% interval from
    # the extremes (6 values); aaa: 0.4..1.6 -> median 1.0; last / first = 1.0 / 0.7
    assert "| `cg` | `fast` | 0.7 [0.1, 1.3] (6) | 1 [0.4, 1.6] (6) | 1.43 |" in table
    # the slow machine is its own line, never averaged with the fast one: 3 values, a median
    assert "| `cg` | `slow` | 6 (3) | 9 (3) | 1.50 |" in table
    assert "| `pinv` | `fast` | 0.5 (1) | inaccurate | - |" in table
    assert "- `fast`: Linux-x, EPYC" in text and "- `slow`:" in text


def test_the_history_figure_draws_a_line_per_solver_and_machine(tmp_path, monkeypatch):
    from relest_opt.reports import history

    new, old = _stores(tmp_path)
    figures = []
    monkeypatch.setattr(history.pyplot(), "close", figures.append)
    stores = [(p, ResultStore(p).records()) for p in (new, old)]
    history.write(tmp_path / "out", stores)
    (ax,) = figures[0].axes
    lines = {bars.get_label(): bars.lines[0] for bars in ax.containers}  # errorbar's
    assert set(lines) == {"cg on fast", "cg on slow", "pinv on fast"}
    assert list(lines["cg on fast"].get_ydata()) == pytest.approx([0.7, 1.0])
    assert list(lines["pinv on fast"].get_xdata()) == [0]  # aaa: no successful run
    # a solver's colour, a machine's marker and line style
    assert lines["cg on fast"].get_color() == lines["cg on slow"].get_color()
    assert lines["cg on fast"].get_color() != lines["pinv on fast"].get_color()
    assert lines["cg on fast"].get_marker() == lines["pinv on fast"].get_marker()
    assert lines["cg on fast"].get_marker() != lines["cg on slow"].get_marker()
    assert lines["cg on fast"].get_linestyle() != lines["cg on slow"].get_linestyle()
    assert [t.get_text() for t in ax.get_xticklabels()] == ["bbb", "aaa"]


def test_the_history_html_has_a_trace_per_solver_and_machine_and_the_environment(tmp_path):
    pytest.importorskip("plotly", reason="the html extra (plotly) is not installed")
    import re

    new, old = _stores(tmp_path)
    out = tmp_path / "h"
    assert main(["report", "--history", new, old, "--out", str(out), "--html"]) == 0
    text = (out / "history.html").read_text()
    (block,) = re.findall(r"Plotly\.newPlot\(\s*\"[^\"]+\",\s*(\[.*?\]),\s*\{", text, re.S)
    traces = {t["name"]: t for t in json.loads(block)}
    assert set(traces) == {"cg on fast", "cg on slow", "pinv on fast"}
    fast = traces["cg on fast"]
    assert fast["x"] == ["bbb", "aaa"] and fast["y"] == pytest.approx([0.7, 1.0])
    assert fast["error_y"]["array"] == pytest.approx([0.6, 0.6])  # 1.3 - 0.7, 1.6 - 1.0
    assert fast["marker"]["symbol"] != traces["cg on slow"]["marker"]["symbol"]
    assert fast["line"]["color"] != traces["pinv on fast"]["line"]["color"]
    assert text.count("<h3>") == 2  # the environment: one block per machine


def test_bad_history_input_is_one_line_and_a_non_zero_exit(tmp_path, capsys):
    new, _ = _stores(tmp_path)
    other = _store(tmp_path / "other.sqlite", [_run("osqp", "ccc", "fast", 0, [1.0], None)])
    damaged = tmp_path / "damaged.sqlite"
    damaged.write_bytes(b"SQLite format 3\x00" + b"\x07" * 3000)
    empty = tmp_path / "empty.sqlite"
    ResultStore(empty).close()
    cases = {
        "no results store at": [str(tmp_path / "absent.sqlite")],
        "damaged.sqlite is damaged": [str(damaged)],
        "holds no runs": [str(empty)],
        "share no solver": [new, other],
    }
    for message, stores in cases.items():
        assert main(["report", "--history", *stores, "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "absent.sqlite").exists()  # a missing store is not created


def test_history_html_without_plotly_is_the_pip_line_before_anything_is_written(
    tmp_path, capsys, monkeypatch
):
    import sys

    new, old = _stores(tmp_path)
    monkeypatch.setitem(sys.modules, "plotly", None)  # as if not installed
    out = tmp_path / "h"
    assert main(["report", "--history", new, old, "--out", str(out), "--html"]) == 2
    err = capsys.readouterr().err
    assert "pip install -e '.[html]'" in err and len(err.splitlines()) == 1
    assert not out.exists()
