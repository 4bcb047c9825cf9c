"""The regression gate (issue 15): verdicts by hand, and a deliberately slowed solver failing
``relest-opt bench --compare`` end to end."""

import textwrap
from pathlib import Path

import pytest

from relest_opt.bench.gate import compare
from relest_opt.cli import main
from relest_opt.core.record import Record

PLUGINS = Path(__file__).resolve().parent / "plugins"


def _runs(times):
    fields = {"build_time": 0.0, "success": True, "status": "converged", "residual": 1e-10}
    return [
        Record(solver=f"s{k}", key=f"k{k}", solve_time=t, residual_tol=1e-8, **fields)
        for k, t in enumerate(times)
    ]


def test_verdicts_by_hand():
    baseline = _runs([0.1, 0.2, 0.3, 0.4, 0.5])
    slowed = _runs([0.1, 0.2, 0.3, 1.2, 0.5])  # s3 three times slower
    gate = compare(slowed, baseline)
    assert [p.label for p in gate.regressions] == ["s3"] and gate.scale == pytest.approx(1.0)
    machine = _runs([0.2, 0.4, 0.6, 0.8, 1.0])  # everything 2x: another machine
    assert compare(machine, baseline).passed
    assert len(compare(machine, baseline, absolute=True).regressions) == 5
    failed = _runs([0.1, 0.2, 0.3, 0.4, 0.5])
    failed[1].success, failed[1].status = False, "inaccurate"
    assert [(p.label, p.verdict) for p in compare(failed, baseline).regressions] == [
        ("s1", "less accurate")
    ]
    worse = _runs([0.1, 0.2, 0.3, 0.4, 0.5])
    worse[2].residual = 5e-9  # within tol, but 50x the baseline's: less accurate
    assert [p.label for p in compare(worse, baseline).regressions] == ["s2"]
    assert compare([*_runs([0.1]), Record(solver="x", key="new")], baseline).passed


def test_a_deliberately_slowed_solver_fails_the_gate(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("PYTHONPATH", str(PLUGINS))  # tests/plugins/gate_plugin.py
    monkeypatch.syspath_prepend(str(PLUGINS))
    sweep = tmp_path / "gate.toml"
    sweep.write_text(
        textwrap.dedent(
            """
            name = "gate"
            [[graphs]]
            family = "ring"
            spec = "ring:{n}"
            sizes = [30]
            [[solvers]]
            name = "gate_plugin:Steady"
            label = "steady-a"
            [[solvers]]
            name = "gate_plugin:Steady"
            label = "steady-b"
            options = { pause = 0.03 }
            [[solvers]]
            name = "gate_plugin:Steady"
            label = "steady-c"
            options = { pause = 0.04 }
            [[solvers]]
            name = "gate_plugin:Slow"
            """
        )
    )
    base, new = tmp_path / "base.sqlite", tmp_path / "new.sqlite"
    assert main(["bench", str(sweep), "--store", str(base), "--quiet"]) == 0
    monkeypatch.setenv("SLOWDOWN", "0.2")
    assert main(["bench", str(sweep), "--store", str(new), "--quiet", "--compare", str(base)]) == 1
    out = capsys.readouterr().out
    assert "1 regression(s)" in out and "slower" in out and "gate_plugin:Slow" in out
    assert main(["bench", str(sweep), "--store", str(base), "--quiet", "--compare", str(base)]) == 0
