"""The regression gate (issue 15): verdicts by hand, and a deliberately slowed solver failing
``relest-opt bench --compare`` end to end."""

import os
import textwrap
from pathlib import Path

import numpy as np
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
    path = os.environ.get("PYTHONPATH")  # tests/plugins/gate_plugin.py, before what was there
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(PLUGINS), *filter(None, [path])]))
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


def _noisy(rng, seconds, slowdown=None, repeats=3, noise=0.1):
    """Records written by hand (no clock is read: the times are drawn from the seeded
    ``rng``), whose repeats scatter by ``noise`` (log-normal), one of them ``slowdown`` x."""
    runs = []
    for k, t in enumerate(seconds):
        factor = slowdown if slowdown and k == 3 else 1.0
        times = (t * factor * rng.lognormal(0.0, noise, repeats)).tolist()
        runs.append(
            Record(
                solver=f"s{k}",
                key=f"k{k}",
                build_time=0.0,
                solve_time=sorted(times)[repeats // 2],
                build_times=[0.0] * repeats,
                solve_times=times,
                residual=1e-10,
                residual_tol=1e-8,
                success=True,
                status="converged",
            )
        )
    return runs


def test_noise_within_the_repeats_never_fails_and_a_real_slowdown_always_does():
    """The gate's rule on synthetic records (deterministic: nothing here is timed, the
    "seconds" are numbers drawn from a seeded generator): five reruns of an unchanged sweep,
    repeats scattered by 10%, pass; a solver made 2x slower fails every time. The issue's
    false alarm, 0.0251 s then against 0.0399 s now with overlapping repeats, is noise."""
    rng = np.random.default_rng(0)
    drawn = [0.03, 0.05, 0.08, 0.1, 0.2, 0.4]  # the runs' typical "seconds", not measured
    baseline = _noisy(rng, drawn)
    for _ in range(5):
        assert compare(_noisy(rng, drawn), baseline).passed
        gate = compare(_noisy(rng, drawn, slowdown=2.0), baseline)
        assert [p.label for p in gate.regressions] == ["s3"]
        assert gate.regressions[0].low > 1.0
    then, now = _runs([0.0251]), _runs([0.0399])
    then[0].build_times, then[0].solve_times = [0.0] * 3, [0.0251, 0.041, 0.045]
    now[0].build_times, now[0].solve_times = [0.0] * 3, [0.0399, 0.042, 0.044]
    (pairing,) = compare(now, then, absolute=True).pairings
    assert pairing.ratio == pytest.approx(1.59, abs=0.01) and pairing.verdict == "ok"
    assert pairing.low < 1.0 < pairing.high


def test_a_missing_baseline_fails_before_the_sweep(tmp_path, monkeypatch, capsys):
    started = []
    monkeypatch.setattr("relest_opt.bench.sweep.run_sweep", lambda *a, **k: started.append(1))
    absent = tmp_path / "none.sqlite"
    assert (
        main(["bench", "quick", "--store", str(tmp_path / "r.sqlite"), "--compare", str(absent)])
        == 2
    )
    assert "no such results store" in capsys.readouterr().err and not started


def test_dry_run_prints_the_plan(capsys):
    assert main(["bench", "quick", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "to do" in out and "estimated time: about" in out
    assert "sigma-eta" in out and "100, 1000, 10000" in out
