"""The isolated-run machinery behind `relest-opt scaling`."""

from relest_opt.runner import exit_reason as _exit_reason
from relest_opt.scaling import scaling, write_report


def test_runs_are_isolated_checked_limited_and_reported(tmp_path):
    runs = scaling(["sparse-direct", "osqp:eps_abs=-1"], "ring", [50], time_limit=30)
    by_solver = {r.solver: r for r in runs}
    assert by_solver["sparse-direct"].status == "converged" and by_solver["sparse-direct"].agree
    assert by_solver["osqp:eps_abs=-1"].status == "refused"
    assert "eps_abs" in by_solver["osqp:eps_abs=-1"].note
    slow = scaling(["sparse-direct"], "regular", [20000, 40000], time_limit=2)
    assert [r.status for r in slow] == ["timeout", "skipped"]
    assert "n=20000" in slow[1].note
    csv_path, md_path = write_report(runs + slow, tmp_path, {"seed": 0}, "relest-opt scaling")
    text = md_path.read_text()
    assert "## ring" in text and "## regular" in text and "`osqp:eps_abs=-1`" in text
    assert csv_path.read_text().count("\n") == 1 + len(runs + slow)  # header + one per run


def test_crashes_are_named_by_signal():
    assert "SIGABRT" in _exit_reason(-6) and "memory" in _exit_reason(-6)
    assert _exit_reason(-11) == "killed by SIGSEGV"
    assert _exit_reason(3) == "process exited with code 3"
