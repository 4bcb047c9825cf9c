"""The Problem's views against independent computations."""

import networkx as nx
import numpy as np
import pytest
from conftest import explicit_cost, labelled

import relest_opt as ro


def test_views_match_the_paper_formulas_for_unit_weights_both_directions():
    G = ro.topologies.paper_small_world7()
    prob = ro.Problem.simulate(G, seed=4)
    meas = {(int(i), int(j)): v for i, j, v in zip(prob.src, prob.dst, prob.values, strict=True)}
    # x~_i = sum_{j in N_i} (x~_ji - x~_ij), printed below eq. (4)
    xt = np.array([sum(meas[(j, i)] - meas[(i, j)] for j in G[i]) for i in range(7)])
    np.testing.assert_allclose(prob.normal.xt, xt, atol=1e-14)
    L = nx.laplacian_matrix(G, nodelist=range(7)).toarray()
    np.testing.assert_allclose(prob.normal.L.toarray(), L)
    A = nx.to_numpy_array(G, nodelist=range(7))
    D = A.sum(axis=1)
    np.testing.assert_allclose(prob.distributed.F0.toarray(), A / D[:, None])  # eq. (8)
    np.testing.assert_allclose(prob.distributed.u0, 0.5 * xt / D)  # eq. (9)


def test_quadratic_view_is_c_transpose_w_c():
    G = ro.topologies.paper_regular8()
    keys = [(u, v) for u, v in G.edges] + [(v, u) for u, v in list(G.edges)[:5]]
    rng = np.random.default_rng(0)
    meas = {k: float(rng.normal()) for k in keys}
    weights = {k: float(rng.uniform(0.5, 3.0)) for k in keys}
    prob = ro.Problem.from_measurements(G, meas, weights)
    C, y = prob.least_squares.C, prob.least_squares.y
    qp = prob.quadratic
    np.testing.assert_allclose((C.T @ C).toarray(), qp.P.toarray(), atol=1e-13)
    np.testing.assert_allclose(C.T @ y, qp.q, atol=1e-13)
    np.testing.assert_allclose(qp.P.toarray(), 2 * prob.normal.L.toarray(), atol=1e-13)
    x = rng.normal(size=prob.n)
    index = {v: i for i, v in enumerate(prob.nodes)}
    expected = explicit_cost(meas, weights, index, x)
    assert prob.cost(x) == pytest.approx(expected, rel=1e-12)
    assert 0.5 * x @ qp.P @ x + qp.q @ x + qp.const == pytest.approx(expected, rel=1e-12)
    assert 0.5 * np.sum((C @ x + y) ** 2) == pytest.approx(expected, rel=1e-12)
    upper = qp.P_upper.toarray()
    np.testing.assert_allclose(np.triu(qp.P.toarray()), upper)


def test_gradient_matches_finite_differences(er_problem):
    x = np.random.default_rng(2).normal(size=er_problem.n)
    step = 1e-6
    numeric = np.array(
        [
            (er_problem.cost(x + step * e) - er_problem.cost(x - step * e)) / (2 * step)
            for e in np.eye(er_problem.n)
        ]
    )
    np.testing.assert_allclose(er_problem.gradient(x), numeric, atol=1e-6)


def test_lstsq_on_least_squares_view_is_the_minimum_norm_solution(er_problem):
    C, y = er_problem.least_squares.C, er_problem.least_squares.y
    x_lstsq = np.linalg.lstsq(C.toarray(), -y, rcond=None)[0]
    sol = ro.solve(er_problem, "sparse-direct")
    np.testing.assert_allclose(sol.x, x_lstsq, atol=1e-12)
    assert abs(x_lstsq.mean()) < 1e-12


def test_distributed_fixed_point_is_the_optimum(er_problem):
    x_star = ro.solve(er_problem, "pinv").x
    view = er_problem.distributed
    np.testing.assert_allclose(view.F0 @ x_star + view.u0, x_star, atol=1e-12)
    np.testing.assert_allclose(np.asarray(view.F0.sum(axis=1)).ravel(), 1.0)
    F, u = view.system(0.3)
    np.testing.assert_allclose(F @ x_star + u, x_star, atol=1e-12)


def test_gradient_from_step_is_the_gradient(er_problem):
    x = np.random.default_rng(5).normal(size=er_problem.n)
    eta = 0.25
    F, u = er_problem.distributed.system(eta)
    step = F @ x + u - x
    grad = er_problem.distributed.gradient_from_step(step, eta)
    np.testing.assert_allclose(grad, er_problem.gradient(x), atol=1e-12)


def test_simulate_is_deterministic_and_draws_two_independent_measurements():
    G = ro.topologies.ring(10)
    a = ro.Problem.simulate(G, seed=7)
    b = ro.Problem.simulate(G, seed=7)
    c = ro.Problem.simulate(G, seed=8)
    np.testing.assert_array_equal(a.values, b.values)
    assert not np.allclose(a.values, c.values)
    assert a.n_measurements == 2 * G.number_of_edges()
    noise = a.values - (a.true_states[a.dst] - a.true_states[a.src])
    assert np.all(np.abs(noise) <= 0.1)
    forward, backward = noise[: a.m], noise[a.m :]
    assert not np.allclose(forward, -backward)  # the two directions are not mirror images


def test_simulate_with_given_states_and_no_noise_recovers_them():
    G = labelled(ro.topologies.grid(3, 4))
    states = {v: float(k) for k, v in enumerate(G)}
    prob = ro.Problem.simulate(G, seed=0, noise="none", states=states)
    x = ro.solve(prob, "sparse-direct").x
    truth = np.array([states[v] for v in prob.nodes])
    np.testing.assert_allclose(x, truth - truth.mean(), atol=1e-12)
    assert prob.states_by_label(x)["agent-0"] == pytest.approx(-truth.mean())


def test_noise_models():
    rng = np.random.default_rng(0)
    assert np.all(np.abs(ro.noise.parse_noise("uniform:0.3").sample(rng, 1000)) <= 0.3)
    gauss = ro.noise.parse_noise("gaussian:2").sample(rng, 20000)
    assert gauss.std() == pytest.approx(2.0, rel=0.05)
    with pytest.raises(ro.InvalidProblem, match="unknown noise"):
        ro.noise.parse_noise("cauchy")


def test_one_way_and_weighted_measurements_solve_the_weighted_least_squares():
    G = labelled(ro.topologies.paper_bipartite5(), "n")
    rng = np.random.default_rng(3)
    edges = list(G.edges)
    meas = {edges[0]: 0.3, edges[1][::-1]: -0.2, edges[2]: 1.0, edges[3]: 0.1, edges[4]: -0.5}
    meas[edges[2][::-1]] = -0.9
    weights = {k: float(rng.uniform(0.2, 5)) for k in meas}
    prob = ro.Problem.from_measurements(G, meas, weights)
    C, y = prob.least_squares.C.toarray(), prob.least_squares.y
    x_lstsq = np.linalg.lstsq(C, -y, rcond=None)[0]
    for name in ("pinv", "sparse-direct"):
        np.testing.assert_allclose(ro.solve(prob, name).x, x_lstsq, atol=1e-12)
    # the weighted degree of an edge measured one way with weight w is w / 2
    k = edges[0]
    i, j = prob.index_of(k[0]), prob.index_of(k[1])
    assert -prob.normal.L[i, j] == pytest.approx(weights[k] / 2)


def test_cost_gap_is_the_exact_difference_of_costs(er_problem):
    x_star = ro.solve(er_problem, "pinv").x
    rng = np.random.default_rng(9)
    x = x_star + rng.normal(scale=0.1, size=er_problem.n)
    expected = er_problem.cost(x) - er_problem.cost(x_star)
    assert er_problem.cost_gap(x, x_star) == pytest.approx(expected, rel=1e-9)
    assert er_problem.cost_gap(x + 3.0, x_star) == pytest.approx(expected, rel=1e-9)
    stack = np.stack([x, x_star + 1.0])
    np.testing.assert_allclose(er_problem.cost_gap(stack, x_star), [expected, 0.0], atol=1e-12)


def test_read_takes_anchors_by_the_files_labels(tmp_path):
    path = tmp_path / "m.csv"
    path.write_text("i,j,value\na,b,1.0\nb,c,2.0\n")
    prob = ro.Problem.read(path, anchors={"a": 10.0})
    solution = ro.solve(prob, "sparse-direct")
    assert prob.anchored and solution.converged
    assert prob.states_by_label(solution.x) == pytest.approx({"a": 10.0, "b": 11.0, "c": 13.0})
