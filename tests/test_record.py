"""One result record from solve to store to report."""

import json
import shutil
from pathlib import Path

import pytest

import relest_opt as ro
from relest_opt.bench.store import ResultStore
from relest_opt.core.record import Record, json_default

# the store of the first version's quick sweep (it was reports/performance/ until the full sweep)
FIRST_STORE = Path(__file__).resolve().parent / "data/first-version-store.sqlite"


def test_a_record_is_built_from_a_solution_its_problem_and_its_check():
    prob = ro.Problem.simulate(ro.graphs.from_spec("er:20:0.3:seed=1"), seed=2)
    ref, sol = ro.solve(prob, "pinv"), ro.solve(prob, "sigma-eta")
    record = Record.from_solution(sol, label="eta*").describe(prob)
    record.add_agreement(ro.agreement(prob, ref, sol), "pinv")
    assert (record.solver, record.label, record.graph, record.n) == (
        "sigma-eta",
        "eta*",
        "er:20:0.3:seed=1",
        20,
    )
    assert record.status == "converged" and record.iterations == sol.iterations
    assert record.gauge == "degree-weighted" and record.success and record.reference == "pinv"
    assert record.gauge_offset == pytest.approx(ref.x.mean() - sol.x.mean())
    text = json.dumps(record.as_dict(), default=json_default)
    assert Record.from_dict(json.loads(text)) == Record.from_dict(record.as_dict())
    with pytest.raises(KeyError, match="no field 'speed'"):
        record.update(speed=1.0)


def test_records_stored_by_the_first_version_read_back(tmp_path):
    copy = tmp_path / "results.sqlite"
    shutil.copy(FIRST_STORE, copy)
    records = ResultStore(copy).records("quick")
    assert len(records) == 160 and all(isinstance(r, Record) for r in records)
    assert all(r.key and r.machine for r in records)
    assert sum(r.success for r in records) > 100
    assert Record.from_dict({"solver": "x", "a_field_from_the_future": 1}).solver == "x"
