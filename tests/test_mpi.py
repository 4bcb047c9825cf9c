"""``mpiexec -n 2 relest-opt mpi`` (issue 16): the schemes as two message-passing processes
reach the in-process iterates and the centralized optimum."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import relest_opt as ro
from relest_opt.graphs import index_from_spec

pytest.importorskip("mpi4py", reason="the mpi extra (mpi4py, mpich) is not installed")
BIN = Path(sys.executable).parent
MPIEXEC = str(BIN / "mpiexec") if (BIN / "mpiexec").exists() else shutil.which("mpiexec")
pytestmark = pytest.mark.skipif(MPIEXEC is None, reason="no mpiexec (the mpi extra brings one)")
SPEC = "grid:20:20"


def _mpi(tmp_path, solver, *extra, spec=SPEC):
    out = tmp_path / f"{solver}{len(extra)}.csv"
    command = [MPIEXEC, "-n", "2", str(BIN / "relest-opt"), "mpi", "--graph", spec, "--seed",
               "3", "--solver", solver, "--output", str(out), "--json", *extra]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}  # no spinning
    done = subprocess.run(command, capture_output=True, text=True, timeout=300, env=env)
    return done, out


@pytest.mark.parametrize("solver", ["sigma-eta", "heavy-ball", "chebyshev", "cg"])
def test_two_processes_reach_the_in_process_iterates_and_the_optimum(tmp_path, solver):
    done, out = _mpi(tmp_path, solver)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    problem = ro.Problem.simulate(index_from_spec(SPEC), seed=3)
    x = np.loadtxt(out, delimiter=",", skiprows=1)[:, 1]
    here = ro.solve(problem, solver)
    assert report["status"] == "converged" and report["iterations"] == here.iterations
    assert np.max(np.abs(x - here.x)) < 1e-12  # the same iterates, additions reordered
    assert ro.agreement(problem, ro.solve(problem, "sparse-direct"), x).agree
    costs = report["mpi"]
    assert costs["ranks"] == 2 and costs["edge_cut"] == 20  # the middle row of the grid
    assert costs["messages_per_iteration_per_rank"][0] == pytest.approx(1.0, abs=0.01)
    assert costs["reductions"] >= (3 if solver == "cg" else 1) * report["iterations"] // 25
    assert costs["bytes_per_iteration_per_rank"][0] == pytest.approx(20 * 8, rel=0.01)


def test_a_scheme_that_is_not_a_message_passing_program_is_refused(tmp_path):
    done, out = _mpi(tmp_path, "lsqr")
    assert done.returncode == 2 and "relest-opt mpi runs sigma0, sigma-eta" in done.stderr
    assert not out.exists()


def test_a_metis_partition_cuts_fewer_edges_and_changes_no_iterate(tmp_path):
    pytest.importorskip("pymetis", reason="pymetis (the mpi extra) is not installed")
    spec = "rgg:600:8:seed=1"  # random numbering: contiguous blocks cut a lot
    plain, out = _mpi(tmp_path, "heavy-ball", spec=spec)
    metis, out_metis = _mpi(tmp_path, "heavy-ball", "--partition", "metis", spec=spec)
    assert plain.returncode == 0 and metis.returncode == 0, metis.stderr
    a, b = json.loads(plain.stdout), json.loads(metis.stdout)
    assert b["mpi"]["partition"] == "metis" and a["iterations"] == b["iterations"]
    assert b["mpi"]["edge_cut"] < a["mpi"]["edge_cut"] / 5
    xa = np.loadtxt(out, delimiter=",", skiprows=1)[:, 1]
    xb = np.loadtxt(out_metis, delimiter=",", skiprows=1)[:, 1]
    assert np.max(np.abs(xa - xb)) < 1e-12  # the same iterates, in the problem's node order


def test_the_mpi_report_measures_and_models_a_step(tmp_path, monkeypatch):
    from relest_opt.reports import mpi as report

    monkeypatch.setattr(report, "SIDES", (20, 40))
    monkeypatch.setattr(report, "STEPS", 50)
    paths = report.write(tmp_path)
    text = paths[0].read_text()
    assert "| 1600 | 2 |" in text and "## Extrapolated to clusters" in text
    assert "latency" in text and (tmp_path / "time_per_step.png").stat().st_size > 10_000


def test_minimum_norm_consensus_over_two_processes_reports_x_star_itself(tmp_path):
    done, out = _mpi(tmp_path, "min-norm-consensus")
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    problem = ro.Problem.simulate(index_from_spec(SPEC), seed=3)
    here = ro.solve(problem, "min-norm-consensus")
    x = np.loadtxt(out, delimiter=",", skiprows=1)[:, 1]
    assert report["status"] == "converged" and report["iterations"] == here.iterations
    assert np.max(np.abs(x - here.x)) < 1e-12  # the same iterates, additions reordered
    x_star = ro.solve(problem, "sparse-direct").x
    assert np.max(np.abs(x - x_star)) < 1e-6  # x* itself: no gauge constant to remove
    # two exchanges a step: the states x and their running averages z
    assert 1.99 <= report["mpi"]["messages_per_iteration_per_rank"][0] <= 2.1


def test_known_nodes_hold_their_values_over_two_processes(tmp_path):
    anchors = ["--anchor", "0", "--anchor", "399"]  # one in each rank's block, true states
    done, out = _mpi(tmp_path, "sigma-eta", *anchors, "-o", "max_iter=50000")
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    simulated = ro.Problem.simulate(index_from_spec(SPEC), seed=3)
    problem = simulated.with_anchors({0: simulated.true_states[0], 399: simulated.true_states[399]})
    here = ro.solve(problem, "sigma-eta", max_iter=50_000)
    x = np.loadtxt(out, delimiter=",", skiprows=1)[:, 1]
    assert report["status"] == "converged" and report["iterations"] == here.iterations
    assert np.max(np.abs(x - here.x)) < 1e-12 and x[0] == simulated.true_states[0]
    assert np.max(np.abs(x - ro.solve(problem, "sparse-direct").x)) < 1e-6  # no gauge: anchored
    refused, _ = _mpi(tmp_path, "heavy-ball", *anchors)
    assert refused.returncode == 2 and "sigma0 and sigma-eta do" in refused.stderr


BUILT_ONLY_ON_RANK_0 = """
import json, sys
from mpi4py import MPI
import relest_opt as ro
from relest_opt.graphs import index_from_spec
from relest_opt.parallel import mpi
comm = MPI.COMM_WORLD
problem = ro.Problem.simulate(index_from_spec("grid:30:30"), seed=1)
solution, _ = mpi.run(comm, problem, sys.argv[1], {}, sys.argv[2])
views = sorted(set(problem.__dict__) & {"normal", "adjacency", "distributed", "quadratic"})
found = comm.gather(views, root=0)
if comm.rank == 0:
    print(json.dumps({"views": found, "status": solution.status}))
"""


@pytest.mark.parametrize(
    ("solver", "method"), [("heavy-ball", "contiguous"), ("min-norm-consensus", "metis")]
)
def test_a_rank_builds_only_its_rows_and_rank_0_the_views_of_the_core_check(
    tmp_path, solver, method
):
    if method == "metis":
        pytest.importorskip("pymetis", reason="pymetis (the mpi extra) is not installed")
    script = tmp_path / "views.py"
    script.write_text(BUILT_ONLY_ON_RANK_0)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    done = subprocess.run([MPIEXEC, "-n", "2", sys.executable, str(script), solver, method],
                          capture_output=True, text=True, timeout=300, env=env)  # fmt: skip
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["status"] == "converged"
    assert report["views"][1] == []  # rank 1: its rows from the pairs, no n x n matrix
    assert "normal" in report["views"][0]  # rank 0: the core's check of the gathered estimate


def test_your_own_measurements_file_runs_over_two_processes(tmp_path):
    simulated = ro.Problem.simulate(index_from_spec("grid:15:15"), seed=2)
    lines = ["i,j,value"] + [
        f"n{i},n{j},{v!r}"
        for i, j, v in zip(
            simulated.src.tolist(), simulated.dst.tolist(), simulated.values.tolist(), strict=True
        )
    ]
    (tmp_path / "meas.csv").write_text("\n".join(lines) + "\n")
    out = tmp_path / "est.csv"
    command = [MPIEXEC, "-n", "2", str(BIN / "relest-opt"), "mpi", "--measurements",
               str(tmp_path / "meas.csv"), "--solver", "chebyshev", "--output", str(out),
               "--json"]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    done = subprocess.run(command, capture_output=True, text=True, timeout=300, env=env)
    assert done.returncode == 0, done.stderr
    problem = ro.Problem.read(tmp_path / "meas.csv")
    here = ro.solve(problem, "chebyshev")
    rows = np.loadtxt(out, delimiter=",", skiprows=1, dtype=str)
    x = rows[:, 1].astype(float)
    assert list(rows[:, 0]) == [str(node) for node in problem.nodes]
    assert json.loads(done.stdout)["iterations"] == here.iterations
    assert np.max(np.abs(x - here.x)) < 1e-12


def test_a_neighbourhood_collective_exchanges_the_same_states(tmp_path):
    plain, out = _mpi(tmp_path, "chebyshev")
    collective, out_c = _mpi(tmp_path, "chebyshev", "--exchange", "neighbourhood")
    assert plain.returncode == 0 and collective.returncode == 0, collective.stderr
    a, b = json.loads(plain.stdout), json.loads(collective.stdout)
    assert b["mpi"]["exchange"] == "neighbourhood" and a["iterations"] == b["iterations"]
    assert b["mpi"]["bytes_per_iteration_per_rank"] == a["mpi"]["bytes_per_iteration_per_rank"]
    assert out.read_text() == out_c.read_text()  # the same halo values, bit for bit
