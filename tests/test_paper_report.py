"""Issue 4: the paper's reproducible claims, and the report generator itself."""

import pytest

import relest_opt as ro
from relest_opt.reports.paper import FIXED, RANDOM, SMALL, write

NETWORKS = {
    **{k: v(0) for k, v in FIXED.items()},
    **{k: v(0) for k, v in RANDOM.items()},
    **{k: v() for k, v in SMALL.items()},
}


@pytest.mark.parametrize("name", list(NETWORKS))
def test_distributed_schemes_reach_the_centralized_solution_where_theory_says(name):
    problem = ro.Problem.simulate(NETWORKS[name], seed=0)
    ref = ro.solve(problem, "pinv")
    bipartite = ro.spectral_summary(problem).is_bipartite
    sigma0 = ro.solve(problem, "sigma0", tol=1e-9, max_iter=20_000)
    assert sigma0.converged is (not bipartite)  # Sigma_0 converges iff non-bipartite (Sec. IV-A)
    if not bipartite:
        assert ro.agreement(problem, ref, sigma0).agree
    sigma_eta = ro.solve(problem, "sigma-eta", tol=1e-9, max_iter=20_000)
    assert sigma_eta.converged  # Sigma_eta* always converges (Sec. IV-B)
    assert ro.agreement(problem, ref, sigma_eta).agree


def test_report_is_complete_and_deterministic(tmp_path):
    first_paths = write(tmp_path / "a", draws=3)
    assert all(path.is_file() for path in first_paths)
    first, second = first_paths[0].read_text(), write(tmp_path / "b", draws=3)[0].read_text()
    assert first == second
    for heading in ("Table I", "Figure 2", "Table II", "Figures 3-4", "Findings"):
        assert f"## {heading}" in first
    for figure in ("fig1_ring_rate.png", "fig2_small_topologies.png", "fig34_cost_36_nodes.png"):
        assert (tmp_path / "a" / figure).stat().st_size > 10_000
    assert "K36 | 1 / 1 |" in first and "Gamma36(3) | 6 / 6 |" in first
