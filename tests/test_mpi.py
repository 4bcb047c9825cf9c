"""``mpiexec -n 2 relest-opt mpi`` (issue 16): the schemes as two message-passing processes
reach the in-process iterates and the centralized optimum."""

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import relest_opt as ro
from relest_opt.graphs import index_from_spec

pytest.importorskip("mpi4py", reason="the mpi extra (mpi4py, mpich) is not installed")
BIN = Path(sys.executable).parent
MPIEXEC = str(BIN / "mpiexec") if (BIN / "mpiexec").exists() else shutil.which("mpiexec")
pytestmark = pytest.mark.skipif(MPIEXEC is None, reason="no mpiexec (the mpi extra brings one)")
SIDE = 12  # a SIDE x SIDE grid, cut by two ranks along its middle row
SPEC = f"grid:{SIDE}:{SIDE}"


def _mpi(tmp_path, solver, *extra, spec=SPEC):
    out = tmp_path / f"{solver}{len(extra)}"  # a folder: one file per rank and an index
    command = [MPIEXEC, "-n", "2", str(BIN / "relest-opt"), "mpi", "--graph", spec, "--seed",
               "3", "--solver", solver, "--output", str(out), "--json", *extra]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}  # no spinning
    done = subprocess.run(command, capture_output=True, text=True, timeout=300, env=env)
    return done, out


def _estimate(out):
    """The estimate the ranks wrote to the folder ``out``, in the node order of integer
    labels (a METIS partition's parts hold nodes in its own order)."""
    from relest_opt.parallel.files import read_estimate

    labels, values = read_estimate(out)
    x = np.empty(values.size)
    x[np.array(labels, dtype=np.int64)] = values
    return x


@pytest.mark.parametrize("solver", ["sigma-eta", "heavy-ball", "chebyshev", "cg"])
def test_two_processes_reach_the_in_process_iterates_and_the_optimum(tmp_path, solver):
    done, out = _mpi(tmp_path, solver)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    problem = ro.Problem.simulate(index_from_spec(SPEC), seed=3)
    x = _estimate(out)
    here = ro.solve(problem, solver)
    assert report["status"] == "converged" and report["iterations"] == here.iterations
    assert np.max(np.abs(x - here.x)) < 1e-12  # the same iterates, additions reordered
    assert ro.agreement(problem, ro.solve(problem, "sparse-direct"), x).agree
    costs = report["mpi"]
    assert costs["ranks"] == 2 and costs["edge_cut"] == SIDE  # the middle row of the grid
    assert costs["messages_per_iteration_per_rank"][0] == pytest.approx(1.0, abs=0.01)
    assert costs["reductions"] >= (3 if solver == "cg" else 1) * report["iterations"] // 25
    assert costs["bytes_per_iteration_per_rank"][0] == pytest.approx(SIDE * 8, rel=0.01)
    _same_communication(report, here)


def _same_communication(report, here):
    """The agents' messages of an MPI run are those of the in-process run (cg: none)."""
    counts = {name: report[name] for name in ("rounds", "messages", "scalars", "bits")}
    expected = here.communication
    assert counts == (dict.fromkeys(counts) if expected is None else expected.as_dict())


def test_a_scheme_that_is_not_a_message_passing_program_is_refused(tmp_path):
    done, out = _mpi(tmp_path, "lsqr")
    assert done.returncode == 2 and "relest-opt mpi runs sigma0, sigma-eta" in done.stderr
    assert not out.exists()


def _against_in_process(done, out, problem, solver, **options):
    """The MPI run's report against ``solver`` in one process: converged in the same
    iterations, the same iterates to 1e-12, the same Communication, and the optimum."""
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    here = ro.solve(problem, solver, **options)
    x = _estimate(out)
    assert report["status"] == "converged" and report["iterations"] == here.iterations
    assert np.max(np.abs(x - here.x)) < 1e-12  # the same iterates, additions reordered
    assert ro.agreement(problem, ro.solve(problem, "sparse-direct"), x).agree
    _same_communication(report, here)
    return report, x


@pytest.mark.parametrize("spec", ["grid:8:8", "ring:12"])
def test_admm_over_two_processes_is_the_in_process_admm(tmp_path, spec):
    # one exchange of x a step; each cut edge's dual replicated on both ranks
    done, out = _mpi(tmp_path, "admm", spec=spec)
    problem = ro.Problem.simulate(index_from_spec(spec), seed=3)
    report, _ = _against_in_process(done, out, problem, "admm")
    assert report["messages"] == 2 * problem.m * report["iterations"]  # one a link a step
    # one halo message a step to the other rank (and one more for the last check)
    assert report["mpi"]["messages_per_iteration_per_rank"][0] == pytest.approx(1.0, abs=0.02)


def test_admm_with_known_nodes_and_a_metis_partition_over_two_processes(tmp_path):
    pytest.importorskip("pymetis", reason="pymetis (the mpi extra) is not installed")
    spec, anchors = "grid:8:8", ["--anchor", "0", "--anchor", "63"]
    done, out = _mpi(tmp_path, "admm", *anchors, "--partition", "metis", spec=spec)
    simulated = ro.Problem.simulate(index_from_spec(spec), seed=3)
    problem = simulated.with_anchors({0: simulated.true_states[0], 63: simulated.true_states[63]})
    report, x = _against_in_process(done, out, problem, "admm")
    assert report["mpi"]["partition"] == "metis" and x[63] == simulated.true_states[63]
    assert np.max(np.abs(x - ro.solve(problem, "sparse-direct").x)) < 1e-6  # no gauge
    assert report["messages"] == (2 * problem.m - 4) * report["iterations"]  # none into anchors


@pytest.mark.parametrize("spec", ["grid:8:8", "ring:12"])
def test_gabp_over_two_processes_is_the_in_process_gabp(tmp_path, spec):
    # each rank sends its agents' messages; the reverse messages of the cut edges come back
    done, out = _mpi(tmp_path, "gabp", spec=spec)
    problem = ro.Problem.simulate(index_from_spec(spec), seed=3)
    report, x = _against_in_process(done, out, problem, "gabp")
    assert report["scalars"] == 2 * report["messages"]  # a precision and an information
    assert report["info"]["reference"] == ro.solve(problem, "gabp").info["reference"]
    assert x[problem.index_of(report["info"]["reference"])] == 0.0  # conditioned on it


def test_gabp_with_known_nodes_over_two_processes(tmp_path):
    spec, anchors = "grid:8:8", ["--anchor", "0", "--anchor", "63"]
    done, out = _mpi(tmp_path, "gabp", *anchors, spec=spec)
    simulated = ro.Problem.simulate(index_from_spec(spec), seed=3)
    problem = simulated.with_anchors({0: simulated.true_states[0], 63: simulated.true_states[63]})
    report, x = _against_in_process(done, out, problem, "gabp")
    assert np.max(np.abs(x - ro.solve(problem, "sparse-direct").x)) < 1e-6  # no gauge
    # the links between free agents only: 2 m less the 2 x 2 links at each corner anchor
    assert report["messages"] == (2 * problem.m - 8) * report["iterations"]


@pytest.mark.parametrize(
    ("spec", "one_way", "extra"),
    [
        ("ring:8", 1.0, ()),  # every link one way: return paths of 7 hops over both ranks
        ("grid:8:8", 0.5, ("--partition", "metis")),
    ],
)
def test_push_sum_over_two_processes_is_the_in_process_push_sum(tmp_path, spec, one_way, extra):
    # the relayed states come from each rank's history of its halo
    done, out = _mpi(tmp_path, "push-sum", "-o", f"one_way={one_way}", *extra, spec=spec)
    problem = ro.Problem.simulate(index_from_spec(spec), seed=3)
    report, x = _against_in_process(done, out, problem, "push-sum", one_way=one_way)
    here = ro.solve(problem, "push-sum", one_way=one_way)
    assert report["info"]["relayed_hops"] == here.info["relayed_hops"] > 0
    assert report["info"]["orientation"] == here.info["orientation"]
    assert abs(float(np.mean(x))) < 1e-8  # min-norm: push-sum's ratio fixes the constant


def test_a_metis_partition_cuts_fewer_edges_and_changes_no_iterate(tmp_path):
    pytest.importorskip("pymetis", reason="pymetis (the mpi extra) is not installed")
    spec = "rgg:600:8:seed=1"  # random numbering: contiguous blocks cut a lot
    plain, out = _mpi(tmp_path, "heavy-ball", spec=spec)
    metis, out_metis = _mpi(tmp_path, "heavy-ball", "--partition", "metis", spec=spec)
    assert plain.returncode == 0 and metis.returncode == 0, metis.stderr
    a, b = json.loads(plain.stdout), json.loads(metis.stdout)
    assert b["mpi"]["partition"] == "metis" and a["iterations"] == b["iterations"]
    assert b["mpi"]["edge_cut"] < a["mpi"]["edge_cut"] / 5
    xa = _estimate(out)
    xb = _estimate(out_metis)
    assert np.max(np.abs(xa - xb)) < 1e-12  # the same iterates, in the problem's node order


def _small_mpi(sizes=(400, 1600), largest=900, steps=50, **extra):
    """The sweep ``mpi`` on smaller grids and fewer steps."""
    from relest_opt.bench.sweep import parse_definition, read_definition

    data, source = read_definition("mpi")
    small = {"grid": list(sizes), "solved": list(sizes[:1]), "largest": [largest]}
    data["graphs"] = [
        {**g, "sizes": small[g["family"]]} if g["family"] in small else g for g in data["graphs"]
    ]
    for entry in data["solvers"]:
        if entry["measure"] == "mpi-step" and entry["options"]["solver"] != "cg":
            options = entry["options"]
            entry["options"] = {
                **options,
                "solver_options": {**options["solver_options"], "max_iter": steps},
            }
    return parse_definition({**data, **extra}, source=source)


def test_the_mpi_report_measures_and_models_a_step(tmp_path, local_runs):
    from relest_opt.bench.store import ResultStore
    from relest_opt.bench.sweep import run_sweep
    from relest_opt.reports import mpi as report

    definition = _small_mpi()
    records = run_sweep(definition, ResultStore(tmp_path / "mpi.sqlite"), local_runs)
    assert len(records) == 11 and all(r.status == "measured" for r in records), [
        (r.label, r.note) for r in records
    ]
    assert {r.n for r in records if r.info["measure"] == "mpi-step"} == {400, 900, 1600}
    solved = [r.info for r in records if r.info.get("solver") == "cg"]
    assert [i["status"] for i in solved] == ["converged"] * 4
    assert all(i["error_bound"] is not None and i["output_mib"] > 0 for i in solved)
    assert all(len(i["peak_mib_per_rank"]) == i["ranks"] for i in solved)
    paths = report.write(tmp_path / "out", records, "relest-opt mpi-report")
    text = paths[0].read_text()
    assert (
        "| 1600 | 2 |" in text and "| 1600 | 4 |" in text and "## Extrapolated to clusters" in text
    )
    assert "## What a rank holds" in text and "| sigma-eta | 1600 |" in text
    assert "The largest solved here: n = 900 on 4 ranks, converged" in text
    assert "| 1e+10 | 100000 |" in text and "GiB per rank" in text
    assert "latency" in text and (tmp_path / "out" / "time_per_step.png").stat().st_size > 10_000
    assert (tmp_path / "out" / "memory_per_rank.png").stat().st_size > 10_000
    assert "for a fixed 50 steps" in text and "11 runs of the sweep `mpi`" in text


def _ranks_alive():
    """The processes of this machine running a rank of a measured MPI run."""
    found = []
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and b"mpi_rank" in (proc / "cmdline").read_bytes():
                found.append(int(proc.name))
        except OSError:
            pass
    return found


def _is_a_rank(pid):
    """Whether ``pid`` runs a rank itself (not the ``mpiexec`` whose command carries it)."""
    try:
        return b"mpiexec" not in (Path("/proc") / str(pid) / "cmdline").read_bytes().split(b"\0")[0]
    except OSError:
        return False


def test_a_measured_mpi_run_killed_at_its_time_limit_leaves_no_process_behind(tmp_path):
    """The runner kills the run's process group at the time limit; Hydra starts its proxy and
    the ranks in sessions of their own, so the ranks watch the run's process and go with it."""
    import threading

    from relest_opt.bench import executors

    # 10^5 steps on 10^5 nodes take far beyond the 4 s limit; the ranks start within a second
    definition = _small_mpi(sizes=(100000,), steps=100000, time_limit=4)
    tasks = [t for t in definition.tasks() if t.label == "sigma-eta, 2 ranks"]
    records, seen = [], []
    run = threading.Thread(target=lambda: records.extend(executors.local()(tasks)))
    run.start()
    while run.is_alive():  # the two ranks were running when the limit struck
        seen.append(sum(_is_a_rank(pid) for pid in _ranks_alive()))
        time.sleep(0.1)
    (record,) = records
    assert record.status == "timeout", record.note
    # both ranks ran when the limit struck (a third process may carry a rank's command line
    # for a moment: a rank forking, seen once under load)
    assert max(seen) >= 2, "the ranks never started: the kill was not put to the test"
    deadline = time.monotonic() + 5
    while _ranks_alive() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not _ranks_alive()


def test_minimum_norm_consensus_over_two_processes_reports_x_star_itself(tmp_path):
    done, out = _mpi(tmp_path, "min-norm-consensus")
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    problem = ro.Problem.simulate(index_from_spec(SPEC), seed=3)
    here = ro.solve(problem, "min-norm-consensus")
    x = _estimate(out)
    assert report["status"] == "converged" and report["iterations"] == here.iterations
    assert np.max(np.abs(x - here.x)) < 1e-12  # the same iterates, additions reordered
    x_star = ro.solve(problem, "sparse-direct").x
    assert np.max(np.abs(x - x_star)) < 1e-6  # x* itself: no gauge constant to remove
    # two exchanges a step: the states x and their running averages z
    assert 1.99 <= report["mpi"]["messages_per_iteration_per_rank"][0] <= 2.1
    _same_communication(report, here)  # the agents': one message of (x_i, z_i) a link
    assert report["scalars"] == 2 * report["messages"] == 2 * 2 * problem.m * here.iterations


def test_known_nodes_hold_their_values_over_two_processes(tmp_path):
    # a 10 x 10 grid: anchored sigma-eta takes ~3 000 steps there, ~15 000 on a 20 x 20
    spec = "grid:10:10"
    anchors = ["--anchor", "0", "--anchor", "99"]  # one in each rank's block, true states
    done, out = _mpi(tmp_path, "sigma-eta", *anchors, "-o", "max_iter=50000", spec=spec)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    simulated = ro.Problem.simulate(index_from_spec(spec), seed=3)
    problem = simulated.with_anchors({0: simulated.true_states[0], 99: simulated.true_states[99]})
    here = ro.solve(problem, "sigma-eta", max_iter=50_000)
    x = _estimate(out)
    assert report["status"] == "converged" and report["iterations"] == here.iterations
    assert np.max(np.abs(x - here.x)) < 1e-12 and x[0] == simulated.true_states[0]
    assert np.max(np.abs(x - ro.solve(problem, "sparse-direct").x)) < 1e-6  # no gauge: anchored
    _same_communication(report, here)  # none into the two anchors (2 neighbours each)
    assert report["messages"] == (2 * problem.m - 4) * here.iterations
    refused, _ = _mpi(tmp_path, "heavy-ball", *anchors, spec=spec)
    assert refused.returncode == 2 and "sigma0, sigma-eta, admm and gabp do" in refused.stderr


PARTS = """
import json, sys
from mpi4py import MPI
import numpy as np
import relest_opt as ro
from relest_opt.graphs import index_from_spec
from relest_opt.parallel import mpi
comm = MPI.COMM_WORLD
spec, solver, method, options = sys.argv[1:4] + [json.loads(sys.argv[4])]
part = mpi.simulated_part(comm, index_from_spec(spec), 1, "uniform", method)
wholes = []
if part._whole is not None:
    make = part._whole
    part._whole = lambda: wholes.append(1) or make()
solution, costs = mpi.run(comm, part, solver, options)
views = sorted(set(part.__dict__) & {"normal", "adjacency", "distributed", "quadratic"})
try:
    part.gradient(np.zeros(part.n))
    refused = ""
except ro.RelestError as exc:
    refused = str(exc)
found = comm.gather([views, int(part.src.size), len(wholes), refused], root=0)
if comm.rank == 0:
    print(json.dumps({"ranks": found, "status": solution.status, "x": solution.x.tolist(),
                      "residual": solution.residual, "error_bound": solution.error_bound,
                      "pairs": 2 * part.m, "cut": costs["edge_cut"]}))
"""


@pytest.mark.parametrize(
    ("spec", "solver", "method", "options", "whole"),
    [
        # the certificate's spanning tree needs every pair: rank 0 builds the whole problem
        # for the error bound alone (the iteration and the residual stay on the ranks' parts)
        ("grid:30:30", "heavy-ball", "contiguous", {"tol": 1e-6}, True),
        ("grid:30:30", "min-norm-consensus", "metis", {}, True),  # and the exact spectrum
        # below 300 nodes the bounds too: two numbers from one whole problem, built once
        ("grid:15:15", "heavy-ball", "contiguous", {"tol": 1e-6}, True),
        # Lanczos over the ranks for the parameters; the whole problem for the bound only
        ("expander:20000:4:seed=2", "heavy-ball", "contiguous", {}, True),
    ],
)
def test_a_rank_holds_only_its_pairs_and_the_check_runs_over_the_ranks(
    tmp_path, spec, solver, method, options, whole
):
    if method == "metis":
        pytest.importorskip("pymetis", reason="pymetis (the mpi extra) is not installed")
    script = tmp_path / "parts.py"
    script.write_text(PARTS)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    done = subprocess.run([MPIEXEC, "-n", "2", sys.executable, str(script), spec, solver, method,
                           json.dumps(options)], capture_output=True, text=True, timeout=300,
                          env=env)  # fmt: skip
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    problem = ro.Problem.simulate(index_from_spec(spec), seed=1)
    here, x = ro.solve(problem, solver, **options), np.array(report["x"])
    assert report["status"] == here.status.value == "converged"
    assert np.max(np.abs(x - here.x)) < 1e-12
    # the core's own numbers for the gathered estimate, computed over the ranks
    assert report["residual"] == pytest.approx(problem.relative_residual(x), rel=1e-9)
    assert report["error_bound"] == pytest.approx(ro.error_bound(problem, x).value, rel=1e-9)
    # each rank holds the pairs that touch its nodes: both hold a cut edge's two pairs
    assert sum(rank[1] for rank in report["ranks"]) == report["pairs"] + 2 * report["cut"]
    for rank, (views, pairs, wholes, refused) in enumerate(report["ranks"]):
        assert views == [] and pairs < 0.8 * report["pairs"]  # no whole matrix on any rank
        assert "needs all the measurements" in refused
        assert wholes == (1 if whole and rank == 0 else 0)


def test_a_block_of_a_simulation_draws_the_whole_simulations_values(monkeypatch):
    from relest_opt.core import problem as module

    monkeypatch.setattr(module, "SIMULATION_CHUNK", 1000)  # many chunks, one split at m
    for spec, noise in [("grid:40:50", "uniform"), ("wgrid:30:30", "gaussian:0.3")]:
        index = index_from_spec(spec)
        whole = ro.Problem.simulate(index, seed=5, noise=noise)
        keep = lambda src, dst: (src < 700) | (dst < 700)  # noqa: E731
        pairs, src, dst, values, weights, truth = module.simulated_pairs(index, 5, noise, keep)
        chosen = np.flatnonzero(keep(whole.src, whole.dst))
        assert np.array_equal(pairs, chosen) and np.array_equal(truth, whole.true_states)
        for mine, theirs in [(src, whole.src), (dst, whole.dst), (values, whole.values),
                             (weights, whole.weights)]:  # fmt: skip
            assert np.array_equal(mine, theirs[chosen])  # bit for bit


def test_your_own_measurements_file_runs_over_two_processes(tmp_path):
    simulated = ro.Problem.simulate(index_from_spec("grid:15:15"), seed=2)
    lines = ["i,j,value"] + [
        f"n{i},n{j},{v!r}"
        for i, j, v in zip(
            simulated.src.tolist(), simulated.dst.tolist(), simulated.values.tolist(), strict=True
        )
    ]
    (tmp_path / "meas.csv").write_text("\n".join(lines) + "\n")
    out = tmp_path / "est"
    command = [MPIEXEC, "-n", "2", str(BIN / "relest-opt"), "mpi", "--measurements",
               str(tmp_path / "meas.csv"), "--solver", "chebyshev", "--output", str(out),
               "--json"]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    done = subprocess.run(command, capture_output=True, text=True, timeout=300, env=env)
    assert done.returncode == 0, done.stderr
    problem = ro.Problem.read(tmp_path / "meas.csv")
    here = ro.solve(problem, "chebyshev")
    from relest_opt.parallel.files import read_estimate

    labels, x = read_estimate(out)  # text labels: each in the part of the rank it hashes to
    by_label = dict(zip(map(str, problem.nodes), here.x.tolist(), strict=True))
    assert sorted(labels) == sorted(by_label)
    assert json.loads(done.stdout)["iterations"] == here.iterations
    assert np.max(np.abs(x - [by_label[label] for label in labels])) < 1e-12


def test_a_neighbourhood_collective_exchanges_the_same_states(tmp_path):
    plain, out = _mpi(tmp_path, "chebyshev")
    collective, out_c = _mpi(tmp_path, "chebyshev", "--exchange", "neighbourhood")
    assert plain.returncode == 0 and collective.returncode == 0, collective.stderr
    a, b = json.loads(plain.stdout), json.loads(collective.stdout)
    assert b["mpi"]["exchange"] == "neighbourhood" and a["iterations"] == b["iterations"]
    assert b["mpi"]["bytes_per_iteration_per_rank"] == a["mpi"]["bytes_per_iteration_per_rank"]
    assert np.array_equal(_estimate(out), _estimate(out_c))  # the same halo values, bit for bit


def test_a_part_refuses_what_needs_every_pair_and_keeps_the_whole_problems_facts():
    from mpi4py import MPI

    from relest_opt.parallel import mpi

    problem = ro.Problem.simulate(index_from_spec("grid:6:7"), seed=2)
    part = mpi.part_of(MPI.COMM_SELF, problem)  # one rank: every pair touches its block
    assert (part.n, part.m, part.n_measurements) == (problem.n, problem.m, problem.n_measurements)
    for name in ("normal", "adjacency", "gradient", "relative_residual", "reduced", "cost",
                 "with_anchors", "least_squares", "coordinate", "distributed"):  # fmt: skip
        with pytest.raises(ro.RelestError, match="needs all the measurements"):
            getattr(part, name)
    solution, _ = mpi.run(MPI.COMM_SELF, part, "chebyshev", {})
    here = ro.solve(problem, "chebyshev")
    assert solution.status == here.status and solution.iterations == here.iterations
    assert solution.error_bound == pytest.approx(here.error_bound, rel=1e-9)


# ---------------------------------------------------------------- no MPI job hangs (issue 30)
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
ENDS_WITHIN = 60  # seconds: every job below ends well within this, or the test fails


def _ranks(n, *args, timeout=ENDS_WITHIN):
    command = [MPIEXEC, "-n", str(n), str(BIN / "relest-opt"), "mpi", *args]
    return subprocess.run(command, capture_output=True, text=True, timeout=timeout, env=ENV)


def _errors(stderr):
    return [line for line in stderr.splitlines() if line.startswith("error:")]


@pytest.mark.parametrize(("ranks", "spec"), [(4, "path:3"), (3, "path:2"), (4, "ring:3")])
def test_more_ranks_than_nodes_is_refused_by_every_rank_before_any_message(ranks, spec):
    done = _ranks(ranks, "--graph", spec, "--solver", "cg")
    assert done.returncode == 2, done.stderr
    (line,) = _errors(done.stderr)  # one line, from rank 0, for every rank
    assert "every rank needs at least one node" in line and "internal error" not in line


def test_a_negative_seed_and_a_graph_too_large_for_memory_are_refused_in_one_line():
    done = _ranks(2, "--graph", "ring:20", "--solver", "cg", "--seed", "-1")
    assert done.returncode == 2
    assert _errors(done.stderr) == ["error: seed must be an integer >= 0 or None, got -1"]
    started = time.monotonic()
    done = _ranks(2, "--graph", "ring:100000000000", "--solver", "cg")
    assert done.returncode == 2 and time.monotonic() - started < 30  # from the spec: no build
    (line,) = _errors(done.stderr)
    assert "has 1e+11 nodes" in line and "this machine has" in line and "GiB" in line


FAILING_RANK = """
import sys
from mpi4py import MPI
from relest_opt.cli import app
from relest_opt.parallel import mpi
kind = {"bug": RuntimeError("a bug on one rank"), "memory": MemoryError()}[sys.argv[1]]
if MPI.COMM_WORLD.Get_rank() == 1:  # this rank fails; rank 0 goes on into cg's collectives
    def failing(*args, **kwargs):
        raise kind
    mpi._cg = failing
sys.exit(app.main(["mpi", "--graph", "grid:20:20", "--solver", "cg"]))
"""


@pytest.mark.parametrize(
    ("kind", "code", "message"),
    [
        ("bug", 3, "internal error (RuntimeError: a bug on one rank)"),
        ("memory", 2, "out of memory"),
    ],
)
def test_an_exception_on_one_rank_ends_the_whole_job(tmp_path, kind, code, message):
    script = tmp_path / "failing.py"
    script.write_text(FAILING_RANK)
    done = subprocess.run([MPIEXEC, "-n", "2", sys.executable, str(script), kind],
                          capture_output=True, text=True, timeout=ENDS_WITHIN, env=ENV)  # fmt: skip
    assert done.returncode == code, done.stderr
    (line,) = _errors(done.stderr)
    assert line.startswith("error: rank 1 of 2: ") and message in line


def _children(pid):
    found = []
    for proc in Path("/proc").iterdir():
        try:
            if (
                proc.name.isdigit()
                and int((proc / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid
            ):
                found.append(int(proc.name))
        except (OSError, ValueError, IndexError):
            pass
    return found


def test_a_stopped_rank_ends_the_job_by_the_watchdog_of_the_others():
    """SIGSTOP one of two ranks mid-run: the other, waiting on it, aborts the whole job after
    --watchdog 3 s, in one line naming where it waited. (The watch starts once MPI has
    started: a rank stopped inside MPI_Init is not seen.)"""
    command = [MPIEXEC, "-n", "2", str(BIN / "relest-opt"), "mpi", "--graph", "grid:100:100",
               "--solver", "sigma0", "-o", "max_iter=100000000", "-o", "tol=1e-300",
               "--watchdog", "3"]  # fmt: skip
    job = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           env=ENV)  # fmt: skip
    ranks, deadline = [], time.monotonic() + 30
    try:
        while len(ranks) < 2 and time.monotonic() < deadline:  # mpiexec -> proxy -> ranks
            ranks = [r for proxy in _children(job.pid) for r in _children(proxy)]
            time.sleep(0.2)
        assert len(ranks) == 2, "the ranks did not start"
        while time.monotonic() < deadline and not all(_threads(r) >= 3 for r in ranks):
            time.sleep(0.2)  # MPI started (its progress thread) and the watchdog's thread
        time.sleep(2)  # into the run
        assert job.poll() is None, job.communicate()
        os.kill(ranks[1], signal.SIGSTOP)
        stopped = time.monotonic()
        _, stderr = job.communicate(timeout=20)
        assert time.monotonic() - stopped < 20
    finally:
        for pid in ranks:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGCONT)
        if job.poll() is None:
            job.kill()
            job.communicate()
    assert job.returncode == 1, stderr
    found = [line for line in stderr.splitlines() if "heard nothing" in line]
    assert len(found) == 1 and found[0].startswith("error: "), stderr
    line = found[0]
    assert "heard nothing from the other ranks for 3 s (waiting in MPI " in line
    assert "--watchdog SECONDS" in line
    deadline = time.monotonic() + 5  # gone soon after the job ends
    while any(_running(pid) for pid in ranks) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_running(pid) for pid in ranks)  # the stopped one too


def _threads(pid):
    try:
        return len(list((Path("/proc") / str(pid) / "task").iterdir()))
    except OSError:
        return 0


def _running(pid):
    """Whether ``pid`` is a process that has not ended (a zombie has)."""
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def test_a_specs_size_is_read_before_it_is_built_and_checked_against_the_memory():
    from relest_opt.graphs import sizes

    assert sizes.spec_size("ring:100000000000") == (10**11, 10**11)
    assert sizes.spec_size("grid:3:4") == (12, 17) == (index_from_spec("grid:3:4").n, 17)
    assert sizes.spec_size("complete:10") == (10, 45) and sizes.spec_size("grid:5")[0] == 25
    assert sizes.spec_size("paper-regular8") is None and sizes.spec_size("nope:3") is None
    sizes.check_fits("grid:1000:1000", ranks_here=2, memory=2**30)  # 0.3 GiB each: fits
    with pytest.raises(
        ro.RelestError, match=r"needs at least 14 GiB on each of the 2 ranks.*has 16 GiB"
    ):
        sizes.check_fits("ring:100000000", ranks_here=2, memory=16 * 2**30)


def test_the_report_reads_a_replicated_term_as_a_share_above_one():
    """``reports.mpi.shares``: a rank holding its share of S beyond C reads 1; a term every
    rank holds whole (here half the problem) reads above 1, growing towards P."""
    from relest_opt.reports.mpi import shares

    def row(n, ranks, peaks, solver="sigma-eta"):
        return {"solver": solver, "n": n, "ranks": ranks, "peak_mib": max(peaks),
                "peak_mib_per_rank": peaks}  # fmt: skip

    rows = [row(10, 1, [100.0]), row(1000, 1, [900.0]), row(1000, 4, [300.0, 280.0, 290.0, 300.0])]
    rows += [row(1000, 1, [900.0], "cg"), row(1000, 4, [100.0 + 400 + 200] * 4, "cg")]
    split = shares(rows)
    assert split[("sigma-eta", 1000)]["C"] == 100.0 and split[("sigma-eta", 1000)]["S"] == 800.0
    assert split[("sigma-eta", 1000)]["ratio"] == {1: 1.0, 4: 1.0}
    assert split[("cg", 1000)]["ratio"][4] == 3.0  # 400 held whole + its 200: 600 / 200
