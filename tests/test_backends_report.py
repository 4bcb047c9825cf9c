"""``relest-opt scaling``: the backends sweep run by the one sweep engine, then its report."""

import csv

from relest_opt.bench.store import ResultStore
from relest_opt.cli import main


def test_scaling_runs_the_backends_sweep_and_writes_its_report(tmp_path, capsys):
    store, out = tmp_path / "s.sqlite", tmp_path / "out"
    argv = ["scaling", "--family", "grid", "--sizes", "16,36", "--solver", "sparse-direct"]
    argv += ["--solver", "sigma-eta", "-o", "sigma-eta.max_iter=2", "--store", str(store)]
    assert main([*argv, "--out", str(out), "--time-limit", "30"]) == 0
    records = ResultStore(store).records("backends")
    assert {(r.label, r.size) for r in records} == {
        (s, n) for s in ("sparse-direct", "sigma-eta") for n in (16, 36)
    }
    direct = [r for r in records if r.solver == "sparse-direct"]
    assert all(r.success and r.reference == "sparse-direct" for r in direct)
    assert all(r.status == "not_converged" for r in records if r.solver == "sigma-eta")
    text = (out / "scaling.md").read_text()
    assert "## grid" in text and "`sigma-eta`" in text and "n=36" in text
    with (out / "scaling.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 4 and {r["status"] for r in rows} == {"converged", "not_converged"}
    # run again: every run is in the store already, nothing is redone
    finished = {r.key: r.finished_at for r in records}
    assert main([*argv, "--out", str(out)]) == 0
    assert {r.key: r.finished_at for r in ResultStore(store).records()} == finished
    capsys.readouterr()


def test_scaling_refuses_an_unknown_family_before_any_run(tmp_path, capsys):
    store = tmp_path / "s.sqlite"
    assert main(["scaling", "--family", "torus", "--store", str(store)]) == 2
    assert "unknown family torus" in capsys.readouterr().err and not store.exists()
