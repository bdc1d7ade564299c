"""Tests of quadformation_env.formation: graphs, rigidity test, realisation, shapes."""

from __future__ import annotations

import itertools
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from quadformation_env.formation import (
    SHAPES,
    FormationGraph,
    NonRigidFormationError,
    UncoveredPairWarning,
    UnrealisableFormationError,
    k5,
    octahedron,
    required_rank,
    rigid_swarm,
    square_pyramid_flexible,
    square_pyramid_k5,
    square_pyramid_one_diagonal,
    tetrahedron,
    triangle,
)
from quadformation_env.formation.shapes import _henneberg_edges

SQUARE = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
CYCLE4 = FormationGraph(4, ((0, 1), (1, 2), (2, 3), (0, 3)), (1.0, 1.0, 1.0, 1.0))


def complete_graph(n: int, distances: list[float]) -> FormationGraph:
    return FormationGraph(n, tuple(itertools.combinations(range(n), 2)), tuple(distances))


def validate_quietly(graph: FormationGraph, positions: np.ndarray | None = None) -> np.ndarray:
    """``graph.validate`` with every warning turned into an error."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return graph.validate(positions)


def assert_realises(graph: FormationGraph, positions: np.ndarray, atol: float = 1e-8) -> None:
    e = graph.edge_array
    lengths = np.linalg.norm(positions[e[:, 0]] - positions[e[:, 1]], axis=-1)
    np.testing.assert_allclose(lengths, graph.distance_array, rtol=0, atol=atol)


# ---------------------------------------------------------------------------- construction


def test_edges_are_normalised_and_distances_follow() -> None:
    g = FormationGraph(3, ((2, 1), (1, 0), (0, 2)), (3.0, 1.0, 2.0))
    assert g.edges == ((0, 1), (0, 2), (1, 2))
    assert g.distances == (1.0, 2.0, 3.0)
    assert g == FormationGraph(3, ((0, 1), (0, 2), (1, 2)), (1.0, 2.0, 3.0))


@pytest.mark.parametrize(
    ("n", "edges", "distances", "match"),
    [
        (3, ((0, 3),), (1.0,), "out of range"),
        (3, ((-1, 2),), (1.0,), "out of range"),
        (3, ((0, 1), (1, 0)), (1.0, 1.0), "duplicate edge"),
        (3, ((1, 1),), (1.0,), "self-loop"),
        (3, ((0, 1),), (0.0,), "distance must be finite and > 0"),
        (3, ((0, 1),), (-1.0,), "distance must be finite and > 0"),
        (3, ((0, 1),), (np.nan,), "distance must be finite and > 0"),
        (3, ((0, 1), (1, 2)), (1.0,), "2 edges but 1 distances"),
        (0, (), (), "positive integer"),
        (3, ((0, 1.5),), (1.0,), "non-integer"),
    ],
)
def test_invalid_graphs_are_rejected(n, edges, distances, match) -> None:
    with pytest.raises(ValueError, match=match):
        FormationGraph(n, edges, distances)


def test_structure_properties() -> None:
    g = square_pyramid_one_diagonal()
    assert g.num_edges == 9
    assert g.neighbours == ((1, 2, 3, 4), (0, 2, 4), (0, 1, 3, 4), (0, 2, 4), (0, 1, 2, 3))
    assert g.max_degree == 4
    assert g.edge_array.dtype == np.int64 and g.edge_array.shape == (9, 2)
    assert g.distance_array.dtype == np.float64 and g.distance_array.shape == (9,)
    adj = g.adjacency
    assert adj.dtype == bool and (adj == adj.T).all() and not adj.diagonal().any()
    assert adj.sum() == 2 * g.num_edges and not adj[1, 3]


def test_from_positions_complete_and_given_edges() -> None:
    g = FormationGraph.from_positions(SQUARE)
    assert g.is_complete and g.num_edges == 6
    np.testing.assert_allclose(sorted(g.distances), [1, 1, 1, 1, np.sqrt(2), np.sqrt(2)])
    assert FormationGraph.from_positions(SQUARE, CYCLE4.edges) == CYCLE4


# ---------------------------------------------------------------------------- rigidity matrix


def test_rigidity_matrix_rows() -> None:
    rng = np.random.default_rng(1)
    p = rng.normal(size=(4, 3))
    g = FormationGraph(4, ((0, 2), (1, 3)), (1.0, 1.0))
    m = g.rigidity_matrix(p)
    assert m.shape == (2, 12)
    expected = np.zeros((2, 4, 3))
    expected[0, 0], expected[0, 2] = p[0] - p[2], p[2] - p[0]
    expected[1, 1], expected[1, 3] = p[1] - p[3], p[3] - p[1]
    np.testing.assert_array_equal(m, expected.reshape(2, 12))


def test_rigidity_matrix_annihilates_rigid_motions() -> None:
    rng = np.random.default_rng(2)
    g = rigid_swarm(8)
    p = rng.normal(size=(8, 3))
    m = g.rigidity_matrix(p)
    for x in np.eye(3):  # translations 1 (x) x
        np.testing.assert_allclose(m @ np.tile(x, 8), 0.0, atol=1e-12)
    for omega in np.eye(3):  # infinitesimal rotations v_i = omega x p_i
        np.testing.assert_allclose(m @ np.cross(omega, p).ravel(), 0.0, atol=1e-12)


def test_rigidity_matrix_is_half_the_jacobian_of_the_edge_function() -> None:
    rng = np.random.default_rng(3)
    g = k5()
    p = rng.normal(size=(5, 3))
    e, d = g.edge_array, g.distance_array

    def ell(flat: np.ndarray) -> np.ndarray:
        q = flat.reshape(5, 3)
        return np.sum((q[e[:, 0]] - q[e[:, 1]]) ** 2, axis=-1) - d**2

    h = 1e-6
    jac = np.stack([(ell(p.ravel() + h * u) - ell(p.ravel() - h * u)) / (2 * h) for u in np.eye(15)], axis=-1)
    np.testing.assert_allclose(g.rigidity_matrix(p), 0.5 * jac, atol=1e-7)


def test_rigidity_functions_are_batch_polymorphic() -> None:
    rng = np.random.default_rng(4)
    g = octahedron()
    p = rng.normal(size=(2, 3, 6, 3))
    p[0, 0, :, 2] = 0.0  # one coplanar (non-rigid) framework in the batch
    m = g.rigidity_matrix(p)
    assert m.shape == (2, 3, 15, 18)
    np.testing.assert_array_equal(m[1, 2], g.rigidity_matrix(p[1, 2]))
    rank = g.rigidity_rank(p)
    margin = g.rigidity_margin(p)
    rigid = g.is_infinitesimally_rigid(p)
    assert rank.shape == margin.shape == rigid.shape == (2, 3)
    assert rank[0, 0] < 12 and not rigid[0, 0] and margin[0, 0] < 1e-12
    assert rigid[1:].all() and rigid[0, 1:].all()
    assert margin[1, 2] == pytest.approx(g.rigidity_margin(p[1, 2]))
    assert isinstance(g.rigidity_rank(p[0, 1]), int)
    assert isinstance(g.is_infinitesimally_rigid(p[0, 1]), bool)


def test_unit_triangle_margin_and_spectrum() -> None:
    g = triangle()
    p = g.realise()
    m = g.rigidity_matrix(p)
    np.testing.assert_allclose(np.linalg.eigvalsh(m @ m.T), [1.5, 1.5, 3.0], atol=1e-12)
    assert g.rigidity_margin(p) == pytest.approx(np.sqrt(1.5), abs=1e-12)
    assert g.is_minimally_rigid(p)


def test_required_rank_and_two_vehicles() -> None:
    assert [required_rank(n) for n in (1, 2, 3, 5)] == [0, 1, 3, 9]
    pair = FormationGraph(2, ((0, 1),), (2.0,))
    p = validate_quietly(pair)
    assert pair.is_infinitesimally_rigid(p) and pair.is_minimally_rigid(p)
    assert pair.rigidity_margin(p) == pytest.approx(2.0 * np.sqrt(2.0))
    with pytest.raises(NonRigidFormationError, match="rank 0, needs 3n-5 = 1"):
        FormationGraph(2, (), ()).validate()


def test_minimal_rigidity() -> None:
    for graph, minimal in [(triangle(), True), (square_pyramid_one_diagonal(), True), (k5(), False)]:
        assert graph.is_minimally_rigid(graph.realise()) is minimal


# ---------------------------------------------------------------------------- rigidity test


@pytest.mark.parametrize(
    "graph",
    [triangle(), tetrahedron(), square_pyramid_k5(), octahedron(), rigid_swarm(50)]
    + [rigid_swarm(n) for n in range(3, 13)]
    + [rigid_swarm(n, layout="cluster") for n in (4, 9, 30)],
    ids=lambda g: f"n{g.n}-E{g.num_edges}",
)
def test_rigid_shapes_validate(graph: FormationGraph) -> None:
    p = validate_quietly(graph)
    assert graph.is_infinitesimally_rigid(p)
    assert graph.rigidity_margin(p) > 1e-3
    assert_realises(graph, p)
    np.testing.assert_allclose(p.mean(axis=0), 0.0, atol=1e-9)


def test_planar_four_cycle_is_not_rigid() -> None:
    assert not CYCLE4.is_infinitesimally_rigid(SQUARE)
    with pytest.raises(NonRigidFormationError, match=r"rank 4, needs 3n-6 = 6 for n = 4") as info:
        CYCLE4.validate(SQUARE)
    assert "coplanar" in str(info.value)
    with pytest.raises(NonRigidFormationError, match=r"rank 4, needs 3n-6 = 6"):
        CYCLE4.validate()


def test_flexible_pyramid_is_not_rigid_and_a_diagonal_is_suggested() -> None:
    g = square_pyramid_flexible()
    with pytest.raises(NonRigidFormationError, match=r"rank 8, needs 3n-6 = 9 for n = 5") as info:
        g.validate()
    assert "add edges such as (0, 2)" in str(info.value) or "add edges such as (1, 3)" in str(info.value)


def test_collinear_triangle_fails() -> None:
    collinear = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    g = FormationGraph.from_positions(collinear)
    assert not g.is_infinitesimally_rigid(collinear)
    with pytest.raises(NonRigidFormationError, match=r"rank 2, needs 3n-6 = 3.*collinear"):
        g.validate(collinear)
    with pytest.raises(NonRigidFormationError, match="collinear"):  # d = 1, 1, 2 realises only collinear
        g.validate()


def test_validate_rejects_positions_that_miss_the_distances() -> None:
    with pytest.raises(ValueError, match=r"edge \(\d, \d\) is 2 m long, desired 1 m"):
        triangle().validate(2.0 * triangle().realise())


# ---------------------------------------------------------------------------- realisation


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_realise_reproduces_distances_at_any_scale(name: str) -> None:
    graph = SHAPES[name](d=2.5)
    p = graph.realise()
    assert p.shape == (graph.n, 3)
    assert_realises(graph, p, atol=2.5e-9)
    np.testing.assert_allclose(np.array(graph.distances) / 2.5, SHAPES[name]().distances, rtol=1e-12)


def test_realise_is_deterministic() -> None:
    g = square_pyramid_one_diagonal()
    np.testing.assert_array_equal(g.realise(seed=3), g.realise(seed=3))


def test_triangle_inequality_conflict_is_named() -> None:
    g = complete_graph(3, [1.0, 3.0, 1.0])  # d01 = 1, d02 = 3, d12 = 1
    with pytest.raises(UnrealisableFormationError, match="triangle inequality") as info:
        g.realise()
    assert "d(0, 2) = 3 m > d(0, 1) + d(1, 2) = 1 + 1 m" in str(info.value)
    with pytest.raises(UnrealisableFormationError):
        g.validate()


def test_triangle_inequality_conflict_in_sparse_graph() -> None:
    g = FormationGraph(4, ((0, 1), (1, 2), (0, 2), (2, 3)), (1.0, 1.0, 3.0, 1.0))
    with pytest.raises(UnrealisableFormationError, match=r"d\(0, 2\) = 3 m > d\(0, 1\) \+ d\(1, 2\)"):
        g.realise()


def test_impossible_tetrahedron_is_named() -> None:
    # Equilateral base of side 1; an apex 0.5 from each corner would have to be closer
    # than the circumradius 1/sqrt(3) = 0.577. Every face satisfies the triangle inequality.
    g = complete_graph(4, [1.0, 1.0, 0.5, 1.0, 0.5, 0.5])
    with pytest.raises(UnrealisableFormationError, match="tetrahedron 0-1-2-3 has impossible edge lengths") as info:
        g.realise()
    message = str(info.value)
    assert "Cayley-Menger" in message and "d(0, 3) = 0.5 m" in message and "d(1, 2) = 1 m" in message


def test_four_dimensional_simplex_reports_residuals() -> None:
    g = complete_graph(5, [1.0] * 10)  # the regular 4-simplex: every tetrahedron is fine
    with pytest.raises(UnrealisableFormationError, match="least-squares") as info:
        g.realise()
    assert "more than 3 dimensions" in str(info.value)
    assert "residual" in str(info.value) and "desired 1 m" in str(info.value)


def test_graph_without_trilateration_order_is_realised() -> None:
    # The bare octahedron (12 edges, no diagonals) is rigid, but after any seed triangle no
    # vertex has 3 placed neighbours, so realise falls back to Levenberg-Marquardt.
    full = octahedron()
    edges = tuple(e for e, d in zip(full.edges, full.distances, strict=True) if d < 1.2)
    g = FormationGraph(6, edges, (1.0,) * len(edges))
    assert g.num_edges == 12
    p = g.realise()
    assert_realises(g, p)
    assert g.is_minimally_rigid(p)


# ---------------------------------------------------------------------------- collision cover


def test_ambiguous_pyramid_warns_about_its_non_adjacent_corners() -> None:
    g = square_pyramid_one_diagonal()
    assert g.uncovered_pairs() == ((1, 3),)
    assert (1, 3) not in g.edges and (0, 2) in g.edges
    with pytest.warns(UncoveredPairWarning, match=r"vehicles 1 and 3 .*1\.41 m apart.*add the edge \(1, 3\)"):
        p = g.validate()
    assert g.is_minimally_rigid(p)
    assert issubclass(UncoveredPairWarning, UserWarning)


def test_complete_graphs_and_swarms_do_not_warn() -> None:
    for g in (k5(), octahedron(), rigid_swarm(30)):
        validate_quietly(g)
        assert g.uncovered_pairs() == ()


def test_cover_factor_controls_the_heuristic() -> None:
    g = square_pyramid_one_diagonal()
    assert g.uncovered_pairs(cover_factor=1.4) == ()  # 1.41 m is not below 1.4 * 1 m
    with pytest.raises(ValueError, match="cover_factor"):
        g.uncovered_pairs(cover_factor=0.0)


# ---------------------------------------------------------------------------- shapes


def test_square_pyramid_geometry() -> None:
    g = square_pyramid_k5(d=2.0)
    lookup = dict(zip(g.edges, g.distances, strict=True))
    for pair in [(0, 1), (1, 2), (2, 3), (0, 3), (0, 4), (1, 4), (2, 4), (3, 4)]:
        assert lookup[pair] == pytest.approx(2.0)
    assert lookup[(0, 2)] == pytest.approx(2.0 * np.sqrt(2)) and lookup[(1, 3)] == pytest.approx(2.0 * np.sqrt(2))
    assert g.is_complete and k5() == square_pyramid_k5()
    assert square_pyramid_flexible().num_edges == 8


def test_octahedron_includes_its_diagonals() -> None:
    g = octahedron()
    assert g.is_complete and g.num_edges == 15
    np.testing.assert_allclose(sorted(g.distances), [1.0] * 12 + [np.sqrt(2)] * 3)


def test_rigid_swarm_is_sparse() -> None:
    g = rigid_swarm(100)
    assert g.max_degree <= 12 and g.num_edges <= 4 * g.n
    assert min(g.distances) == pytest.approx(1.0)
    assert rigid_swarm(100, layout="cluster").max_degree <= 42
    with pytest.raises(ValueError, match="n >= 3"):
        rigid_swarm(2)
    with pytest.raises(ValueError, match="unknown layout"):
        rigid_swarm(5, layout="ring")


@pytest.mark.parametrize("n", [3, 4, 7, 20])
def test_henneberg_step_gives_a_minimally_rigid_graph(n: int) -> None:
    points = rigid_swarm(n).realise()
    g = FormationGraph.from_positions(points, _henneberg_edges(points))
    assert g.num_edges == 3 * n - 6 and g.is_minimally_rigid(points)


# ---------------------------------------------------------------------------- properties

coordinate = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False, allow_infinity=False)


def spread_points(min_n: int, max_n: int) -> st.SearchStrategy[np.ndarray]:
    """Point sets (n, 3) that are neither clustered nor close to collinear/coplanar."""

    def well_spread(points: np.ndarray) -> bool:
        n = points.shape[0]
        gaps = np.linalg.norm(points[:, None] - points[None], axis=-1)[np.triu_indices(n, 1)]
        spread = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
        return gaps.min() > 0.2 and spread[min(n - 1, 3) - 1] > 0.3

    return (
        st.integers(min_n, max_n)
        .flatmap(lambda n: st.lists(st.tuples(coordinate, coordinate, coordinate), min_size=n, max_size=n))
        .map(lambda rows: np.array(rows, dtype=np.float64))
        .filter(well_spread)
    )


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(spread_points(3, 8))
def test_complete_graph_of_spread_points_is_rigid_and_realised(points: np.ndarray) -> None:
    g = FormationGraph.from_positions(points)
    assert g.is_infinitesimally_rigid(points)
    p = g.realise()
    given_gaps = np.linalg.norm(points[:, None] - points[None], axis=-1)
    realised_gaps = np.linalg.norm(p[:, None] - p[None], axis=-1)
    np.testing.assert_allclose(realised_gaps, given_gaps, atol=1e-8 * given_gaps.max())


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(spread_points(4, 9))
def test_henneberg_graph_of_spread_points_is_realised(points: np.ndarray) -> None:
    try:
        edges = _henneberg_edges(points)
    except ValueError:  # a vertex coplanar with every earlier triple: not this test's subject
        return
    g = FormationGraph.from_positions(points, edges)
    assert g.is_minimally_rigid(points)
    assert_realises(g, g.realise(), atol=1e-8 * max(g.distances))
