"""Formation graphs: edges, desired distances, rigidity matrix and rigidity test.

Implements ``docs/controller.md`` §3. Vertices are vehicles ``0..n-1`` (0-based; that page
numbers them ``1..n``). Positions are world-frame coordinates in metres, shape
``(..., n, 3)``; every function that takes positions accepts any number of leading batch
dimensions unless its docstring says otherwise.

For an edge ``(i, j)`` with ``p~_ij = p_i - p_j`` the edge function is
``l_ij = |p~_ij|^2 - d_ij^2`` and the rigidity matrix ``M = 1/2 dl/dp`` has, in the row of
that edge, ``p~_ij^T`` in block ``i`` and ``-p~_ij^T`` in block ``j``. A framework of
``n >= 3`` vehicles is infinitesimally rigid iff ``rank M = 3n - 6``.
"""

from __future__ import annotations

import itertools
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import shortest_path
from scipy.spatial.transform import Rotation

from .._validate import MAX_MAGNITUDE, POSITIVE

__all__ = [
    "FormationGraph",
    "NonRigidFormationError",
    "UncoveredPairWarning",
    "UnrealisableFormationError",
    "required_rank",
]

# Relative tolerance below which a non-edge pair counts as "closer than the cover
# distance" (so that pairs sitting exactly at the threshold, up to round-off in the
# realisation, are not flagged).
_COVER_RTOL = 1e-6
# A realisation is accepted when every edge length is within this fraction of the
# largest desired distance.
_REALISE_RTOL = 1e-9
# Given positions must reproduce the desired distances to this fraction of the largest.
_POSITIONS_RTOL = 1e-6
_NUM_RANDOM_STARTS = 12
# Levenberg-Marquardt: relative tolerances on the cost, the step and the gradient (MINPACK
# needs them above machine epsilon), and the most residual evaluations per start.
_LM_TOL = 1e-15
_MAX_LM_EVALUATIONS = 3000
_MAX_LISTED = 6


class UnrealisableFormationError(ValueError):
    """The desired distances cannot be realised by points in 3D space."""


class NonRigidFormationError(ValueError):
    """The formation is not infinitesimally rigid at its realisation."""


class UncoveredPairWarning(UserWarning):
    """Two non-neighbours sit close together in the reference shape (docs/controller.md §3)."""


def required_rank(n: int) -> int:
    """Rank of the rigidity matrix of an infinitesimally rigid framework of ``n`` points.

    ``3n - 6`` for ``n >= 3`` (3D space has 6 rigid motions). For ``n = 2`` a single
    edge is rigid and the two points have only 5 independent rigid motions (rotation
    about their common axis moves nothing), so the rank needed is ``3n - 5 = 1``. A single
    point (``n = 1``) is trivially rigid: rank 0.

    Args:
        n: number of vertices.

    Returns:
        The required rank.
    """
    if n >= 3:
        return 3 * n - 6
    return 1 if n == 2 else 0


def _rank_phrase(n: int) -> str:
    if n >= 3:
        return f"3n-6 = {3 * n - 6}"
    if n == 2:
        return "3n-5 = 1"
    return "0"


def _pair(edge: tuple[int, int]) -> str:
    return f"({edge[0]}, {edge[1]})"


def _format_values(values: np.ndarray) -> str:
    return "[" + ", ".join(f"{v:.3g}" for v in values) + "]"


def _rigidity_matrix(positions: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Rigidity matrix of the rows ``edges`` (int (E, 2)); positions (..., n, 3) -> (..., E, 3n)."""
    n = positions.shape[-2]
    num_edges = edges.shape[0]
    diff = positions[..., edges[:, 0], :] - positions[..., edges[:, 1], :]  # (..., E, 3)
    matrix = np.zeros((*positions.shape[:-2], num_edges, n, 3))
    rows = np.arange(num_edges)
    matrix[..., rows, edges[:, 0], :] = diff
    matrix[..., rows, edges[:, 1], :] = -diff
    return matrix.reshape(*positions.shape[:-2], num_edges, 3 * n)


def _singular_values(matrix: np.ndarray) -> np.ndarray:
    """Singular values (..., min(E, 3n)), descending; an empty matrix gives an empty axis."""
    if 0 in matrix.shape[-2:]:
        return np.zeros((*matrix.shape[:-2], 0))
    return np.linalg.svd(matrix, compute_uv=False)


def _rank_from_singular_values(sigma: np.ndarray, tol: float) -> np.ndarray:
    if sigma.shape[-1] == 0:
        return np.zeros(sigma.shape[:-1], dtype=np.int64)
    return np.sum(sigma > tol * sigma[..., :1], axis=-1)


def _scalar_or_array(value: np.ndarray, batched: bool) -> np.ndarray | int | float | bool:
    """The array for batched input, else its single element as a Python scalar."""
    return value if batched else value.item()


def _classical_mds(squared_distances: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Classical multidimensional scaling into 3D (the double-centred Gram matrix and LAPACK's
    symmetric eigensolver; scipy has no classical MDS, and the eigenvalues are needed whole
    for :meth:`FormationGraph.realise`'s embeddability verdict).

    Args:
        squared_distances: (n, n) symmetric matrix of squared distances, m^2.

    Returns:
        ``(positions, eigenvalues)``: centred positions (n, 3) in m from the three largest
        eigenvalues of the Gram matrix, and all its eigenvalues (n,), descending.
    """
    n = squared_distances.shape[0]
    centring = np.eye(n) - np.full((n, n), 1.0 / n)
    gram = -0.5 * centring @ squared_distances @ centring
    eigenvalues, eigenvectors = np.linalg.eigh(0.5 * (gram + gram.T))
    order = np.argsort(eigenvalues)[::-1]
    eigenvalues, eigenvectors = eigenvalues[order], eigenvectors[:, order]
    positions = np.zeros((n, 3))
    k = min(n, 3)
    positions[:, :k] = eigenvectors[:, :k] * np.sqrt(np.clip(eigenvalues[:k], 0.0, None))
    return positions, eigenvalues


def _shortest_path_lengths(n: int, edges: np.ndarray, distances: np.ndarray) -> np.ndarray:
    """All-pairs shortest path lengths along the graph (``scipy.sparse.csgraph``), (n, n), m.

    Pairs in different connected components get the sum of all edge lengths plus one
    largest edge, an over-estimate that keeps the components apart.
    """
    graph = coo_matrix((distances, (edges[:, 0], edges[:, 1])), shape=(n, n)).tocsr()
    lengths = shortest_path(graph, directed=False)
    far = distances.sum() + (distances.max() if distances.size else 1.0)
    lengths[~np.isfinite(lengths)] = far
    return lengths


def _edge_length_errors(positions: np.ndarray, edges: np.ndarray, distances: np.ndarray) -> np.ndarray:
    """Realised minus desired edge length (E,), m."""
    diff = positions[edges[:, 0]] - positions[edges[:, 1]]
    return np.linalg.norm(diff, axis=-1) - distances


def _levenberg_marquardt(start: np.ndarray, edges: np.ndarray, distances: np.ndarray) -> np.ndarray:
    """Minimise sum_e (|p_i - p_j|^2 - d_e^2)^2 from ``start`` (n, 3); returns positions (n, 3).

    MINPACK's Levenberg-Marquardt (``scipy.optimize.least_squares(method="lm")``) with the
    analytic Jacobian ``2 M``. Its damping also regularises the six rigid-motion directions,
    in which the Gauss-Newton matrix is always singular. MINPACK needs at least as many
    residuals as unknowns, and a minimally rigid graph has ``3n - 6`` edges for ``3n``
    coordinates, so the residual vector is padded with zeros to ``3n`` rows (the cost and its
    minimisers are unchanged).
    """
    n = start.shape[0]
    squared = distances**2
    pad = max(3 * n - edges.shape[0], 0)

    def residual(flat: np.ndarray) -> np.ndarray:
        diff = flat.reshape(n, 3)[edges[:, 0]] - flat.reshape(n, 3)[edges[:, 1]]
        return np.concatenate([np.einsum("ek,ek->e", diff, diff) - squared, np.zeros(pad)])

    def jacobian(flat: np.ndarray) -> np.ndarray:
        return np.concatenate([2.0 * _rigidity_matrix(flat.reshape(n, 3), edges), np.zeros((pad, 3 * n))])

    solution = least_squares(residual, start.ravel(), jac=jacobian, method="lm", x_scale=1.0, ftol=_LM_TOL,
                             xtol=_LM_TOL, gtol=_LM_TOL, max_nfev=_MAX_LM_EVALUATIONS)
    return _aligned(solution.x.reshape(n, 3), start)


def _aligned(points: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``points`` (n, 3) moved by the proper rigid motion that best fits them to ``reference`` (n, 3)
    in least squares (Kabsch, ``scipy.spatial.transform.Rotation.align_vectors``)."""
    centre, ref_centre = points.mean(axis=0), reference.mean(axis=0)
    with warnings.catch_warnings():  # collinear points (n = 2) leave the spin about their line free
        warnings.simplefilter("ignore", UserWarning)
        rotation, _ = Rotation.align_vectors(reference - ref_centre, points - centre)
    return rotation.apply(points - centre) + ref_centre


def _trilateration_orders(neighbours: Sequence[set[int]], max_seeds: int = 3) -> Iterable[list[int]]:
    """Vertex orders in which every vertex after a seed triangle has >= 3 earlier neighbours.

    Yields one order per seed triangle that reaches every vertex (at most ``max_seeds``
    seeds are tried). The set a seed reaches does not depend on the choices made on the
    way, so a greedy pass per seed decides it.
    """
    n = len(neighbours)
    tried = 0
    for i in range(n):
        for j in sorted(v for v in neighbours[i] if v > i):
            for k in sorted(v for v in neighbours[i] & neighbours[j] if v > j):
                tried += 1
                if tried > max_seeds:
                    return
                order = [i, j, k]
                placed = set(order)
                count = [len(neighbours[v] & placed) for v in range(n)]
                while len(order) < n:
                    ready = [v for v in range(n) if v not in placed and count[v] >= 3]
                    if not ready:
                        break
                    v = max(ready, key=lambda u: (count[u], -u))
                    order.append(v)
                    placed.add(v)
                    for u in neighbours[v]:
                        count[u] += 1
                if len(order) == n:
                    yield order


def _sphere_intersections(centres: np.ndarray, radii: np.ndarray) -> list[np.ndarray]:
    """Points at ``radii`` (3,) from three ``centres`` (3, 3): 0, 1 or 2 points (3,)."""
    c1, c2, c3 = centres
    r1, r2, r3 = radii
    base = np.linalg.norm(c2 - c1)
    ex = (c2 - c1) / base
    i = ex @ (c3 - c1)
    ey = c3 - c1 - i * ex
    j = np.linalg.norm(ey)
    ey /= j
    ez = np.cross(ex, ey)
    x = (r1**2 - r2**2 + base**2) / (2 * base)
    y = (r1**2 - r3**2 + i**2 + j**2) / (2 * j) - i * x / j
    z2 = r1**2 - x**2 - y**2
    scale2 = max(r1, r2, r3, base) ** 2
    if z2 < -1e-9 * scale2:
        return []
    foot = c1 + x * ex + y * ey
    if z2 <= 1e-18 * scale2:
        return [foot]
    z = np.sqrt(z2)
    return [foot + z * ez, foot - z * ez]


def _trilaterate(
    order: Sequence[int],
    neighbours: Sequence[set[int]],
    lookup: dict[tuple[int, int], float],
    max_nodes: int = 3_000,
) -> np.ndarray | None:
    """Place vertices in ``order`` by intersecting spheres, backtracking over the mirror choices.

    Hand-written: a start for :func:`_levenberg_marquardt` specific to distance graphs
    (scipy has no trilateration or branch-and-prune search).

    The seed triangle is placed in the plane z = 0. Each later vertex is placed from the
    best-conditioned triple of its placed neighbours; its other placed neighbours prune the
    candidates. Of two candidates the one farther from every placed vertex is tried first,
    which favours the spread-out realisation over a folded one.

    Returns:
        Positions (n, 3) that approximately realise the distances (to be polished), or
        ``None`` when the search fails or exceeds ``max_nodes``.
    """

    def dist(u: int, v: int) -> float:
        return lookup[(min(u, v), max(u, v))]

    n = len(order)
    positions = np.zeros((n, 3))
    a, b, c = order[:3]
    dab, dac, dbc = dist(a, b), dist(a, c), dist(b, c)
    x = (dac**2 - dbc**2 + dab**2) / (2 * dab)
    y2 = dac**2 - x**2
    if y2 < -1e-9 * max(dab, dac, dbc) ** 2:
        return None
    positions[b] = [dab, 0.0, 0.0]
    positions[c] = [x, np.sqrt(max(y2, 0.0)), 0.0]
    tol = 1e-6 * max(lookup.values())

    def candidates(step: int) -> list[np.ndarray]:
        v = order[step]
        placed = order[:step]
        anchors = [u for u in placed if u in neighbours[v]]
        best, best_quality = None, 0.0
        for triple in itertools.combinations(anchors, 3):
            pts = positions[list(triple)]
            e1, e2 = pts[1] - pts[0], pts[2] - pts[0]
            quality = np.linalg.norm(np.cross(e1, e2)) / max(np.linalg.norm(e1) * np.linalg.norm(e2), 1e-300)
            if quality > best_quality:
                best, best_quality = triple, quality
            if quality > 0.5:
                break
        if best is None or best_quality < 1e-6:
            return []
        points = _sphere_intersections(positions[list(best)], np.array([dist(u, v) for u in best]))
        checked = [p for p in points if all(abs(np.linalg.norm(p - positions[u]) - dist(u, v)) < tol for u in anchors)]
        others = positions[list(placed)]
        return sorted(checked, key=lambda p: -np.min(np.linalg.norm(others - p, axis=-1)))

    stack = [candidates(3)] if n > 3 else []
    nodes = 0
    while stack:
        options = stack[-1]
        if not options:
            stack.pop()
            continue
        nodes += 1
        if nodes > max_nodes:
            return None
        step = 2 + len(stack)
        positions[order[step]] = options.pop(0)
        if step + 1 == n:
            return positions
        stack.append(candidates(step + 1))
    return positions if n == 3 else None


def _enumerate_cliques(adjacency: np.ndarray, size: int, limit: int = 200_000) -> np.ndarray:
    """Up to ``limit`` cliques of ``size`` (3 or 4) vertices, as sorted index rows (K, size)."""
    n = adjacency.shape[0]
    neighbours = [set(np.flatnonzero(adjacency[i]).tolist()) for i in range(n)]
    found: list[tuple[int, ...]] = []

    def extend(clique: tuple[int, ...], candidates: set[int]) -> None:
        if len(found) >= limit:
            return
        if len(clique) == size:
            found.append(clique)
            return
        for v in sorted(c for c in candidates if c > clique[-1]):
            extend((*clique, v), candidates & neighbours[v])

    for i in range(n):
        extend((i,), neighbours[i])
    return np.array(found, dtype=np.int64).reshape(-1, size)


@dataclass(frozen=True)
class FormationGraph:
    """An undirected formation graph with desired inter-vehicle distances.

    Edges are normalised on construction: each pair is stored as ``(i, j)`` with
    ``i < j`` and the edges are sorted, the distances permuted with them.

    Attributes:
        n: number of vehicles (vertices), ``n >= 1``.
        edges: ``E`` pairs of 0-based vertex indices, ``i < j``, sorted, no duplicates.
        distances: desired distance ``d_ij > 0`` of each edge, m, in the order of ``edges``.
    """

    n: int
    edges: tuple[tuple[int, int], ...]
    distances: tuple[float, ...]

    def __post_init__(self) -> None:
        n = self.n
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"n must be a positive integer (number of vehicles), got {n!r}")
        if not isinstance(self.distances, (tuple, list, np.ndarray)):
            raise ValueError(f"FormationGraph.distances must be a sequence of desired distances (m), one per edge, "
                             f"got {self.distances!r}")
        edges_in = [tuple(e) for e in self.edges]
        distances_in = list(self.distances)
        if len(edges_in) != len(distances_in):
            raise ValueError(
                f"got {len(edges_in)} edges but {len(distances_in)} distances; give one desired distance per edge"
            )
        normalised: dict[tuple[int, int], float] = {}
        for edge, dist in zip(edges_in, distances_in, strict=True):
            if len(edge) != 2:
                raise ValueError(f"edge {edge!r} is not a pair of vertex indices")
            i, j = (int(v) for v in edge)
            if i != edge[0] or j != edge[1]:
                raise ValueError(f"edge {edge!r} has non-integer vertex indices")
            if not (0 <= i < n and 0 <= j < n):
                raise ValueError(f"edge {edge!r}: vertex index out of range 0..{n - 1} (n = {n})")
            if i == j:
                raise ValueError(f"edge {edge!r} is a self-loop")
            key = (min(i, j), max(i, j))
            if key in normalised:
                raise ValueError(f"duplicate edge {_pair(key)} (given as {edge!r})")
            if not POSITIVE.accepts(dist):
                raise ValueError(f"FormationGraph.distances: edge {_pair(key)}: desired distance must be finite and "
                                 f"> 0 (at most {MAX_MAGNITUDE:g} m), got {dist!r}")
            normalised[key] = float(dist)
        keys = sorted(normalised)
        object.__setattr__(self, "n", int(n))
        object.__setattr__(self, "edges", tuple(keys))
        object.__setattr__(self, "distances", tuple(normalised[k] for k in keys))

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_positions(cls, positions: np.ndarray, edges: Iterable[tuple[int, int]] | None = None) -> FormationGraph:
        """Graph whose desired distances are measured from a reference shape.

        Args:
            positions: reference positions (n, 3), m.
            edges: vertex pairs; ``None`` means the complete graph (every pair).

        Returns:
            The graph with ``d_ij = |p_i - p_j|`` on every edge.
        """
        positions = np.asarray(positions, dtype=np.float64)
        if positions.ndim != 2 or positions.shape[1] != 3:
            raise ValueError(f"positions must have shape (n, 3), got {positions.shape}")
        n = positions.shape[0]
        pairs = list(itertools.combinations(range(n), 2)) if edges is None else [tuple(e) for e in edges]
        dists = [float(np.linalg.norm(positions[i] - positions[j])) for i, j in pairs]
        return cls(n, tuple(pairs), tuple(dists))

    # ------------------------------------------------------------------ structure

    @property
    def num_edges(self) -> int:
        """Number of edges ``E``."""
        return len(self.edges)

    @property
    def required_rank(self) -> int:
        """Rigidity-matrix rank of an infinitesimally rigid realisation (see ``required_rank``)."""
        return required_rank(self.n)

    @property
    def is_complete(self) -> bool:
        """Whether every pair of vehicles is an edge."""
        return self.num_edges == self.n * (self.n - 1) // 2

    @property
    def neighbours(self) -> tuple[tuple[int, ...], ...]:
        """Sorted neighbour indices of each vertex, a tuple of ``n`` tuples."""
        lists: list[list[int]] = [[] for _ in range(self.n)]
        for i, j in self.edges:
            lists[i].append(j)
            lists[j].append(i)
        return tuple(tuple(sorted(v)) for v in lists)

    @property
    def max_degree(self) -> int:
        """Largest number of neighbours of any vertex."""
        return max((len(v) for v in self.neighbours), default=0)

    @property
    def edge_array(self) -> np.ndarray:
        """Edges as an int64 array (E, 2) (a fresh copy)."""
        return np.array(self.edges, dtype=np.int64).reshape(-1, 2)

    @property
    def distance_array(self) -> np.ndarray:
        """Desired distances as a float64 array (E,), m (a fresh copy)."""
        return np.array(self.distances, dtype=np.float64)

    @property
    def adjacency(self) -> np.ndarray:
        """Symmetric boolean adjacency matrix (n, n), False on the diagonal."""
        adj = np.zeros((self.n, self.n), dtype=bool)
        e = self.edge_array
        adj[e[:, 0], e[:, 1]] = True
        adj[e[:, 1], e[:, 0]] = True
        return adj

    # ------------------------------------------------------------------ rigidity

    def _check_positions(self, positions: np.ndarray) -> np.ndarray:
        positions = np.asarray(positions, dtype=np.float64)
        if positions.ndim < 2 or positions.shape[-2:] != (self.n, 3):
            raise ValueError(f"positions must have shape (..., {self.n}, 3), got {positions.shape}")
        return positions

    def rigidity_matrix(self, positions: np.ndarray) -> np.ndarray:
        """Rigidity matrix ``M = 1/2 dl/dp`` (docs/controller.md §3).

        Args:
            positions: (..., n, 3), m.

        Returns:
            (..., E, 3n): the row of edge ``(i, j)`` holds ``(p_i - p_j)^T`` in columns
            ``3i:3i+3`` and ``-(p_i - p_j)^T`` in columns ``3j:3j+3``. Units m.
        """
        return _rigidity_matrix(self._check_positions(positions), self.edge_array)

    def rigidity_rank(self, positions: np.ndarray, tol: float = 1e-8) -> int | np.ndarray:
        """Numerical rank of the rigidity matrix.

        Args:
            positions: (..., n, 3), m.
            tol: singular values above ``tol * sigma_1`` count.

        Returns:
            The rank: an int for (n, 3) input, an int64 array (...) for batched input.
        """
        positions = self._check_positions(positions)
        sigma = _singular_values(self.rigidity_matrix(positions))
        return _scalar_or_array(_rank_from_singular_values(sigma, tol), positions.ndim > 2)

    def is_infinitesimally_rigid(self, positions: np.ndarray, tol: float = 1e-8) -> bool | np.ndarray:
        """Whether ``rank M(p) == required_rank(n)`` (``3n - 6`` for ``n >= 3``).

        For ``n = 2`` the test is rank 1 (= ``3n - 5``): the single edge must exist and
        the two points must be distinct. A single vehicle is always rigid.

        Args:
            positions: (..., n, 3), m.
            tol: relative singular-value tolerance, see ``rigidity_rank``.

        Returns:
            A bool, or a bool array (...) for batched input.
        """
        rank = np.asarray(self.rigidity_rank(positions, tol))
        result = rank == self.required_rank
        return _scalar_or_array(result, rank.ndim > 0)

    def is_minimally_rigid(self, positions: np.ndarray, tol: float = 1e-8) -> bool | np.ndarray:
        """Infinitesimally rigid with exactly ``required_rank(n)`` edges (no redundant edge).

        Args:
            positions: (..., n, 3), m.
            tol: relative singular-value tolerance, see ``rigidity_rank``.

        Returns:
            A bool, or a bool array (...) for batched input.
        """
        rigid = np.asarray(self.is_infinitesimally_rigid(positions, tol))
        result = rigid & (self.num_edges == self.required_rank)
        return _scalar_or_array(result, rigid.ndim > 0)

    def rigidity_margin(self, positions: np.ndarray) -> float | np.ndarray:
        """The ``(3n-6)``-th singular value of ``M``, a continuous rigidity margin, m.

        It is (numerically) 0 when the framework is not infinitesimally rigid; for a minimally rigid
        framework its square is ``lambda_min(M M^T)``. For ``n = 2`` it is the first
        singular value (``sqrt(2) |p_0 - p_1|`` with the edge), for ``n = 1`` it is ``inf``.

        Args:
            positions: (..., n, 3), m.

        Returns:
            A float, or a float array (...) for batched input.
        """
        positions = self._check_positions(positions)
        batch = positions.shape[:-2]
        k = self.required_rank
        if k == 0:
            margin = np.full(batch, np.inf)
        else:
            sigma = _singular_values(self.rigidity_matrix(positions))
            margin = sigma[..., k - 1] if sigma.shape[-1] >= k else np.zeros(batch)
        return _scalar_or_array(np.asarray(margin), positions.ndim > 2)

    # ------------------------------------------------------------------ realisation

    @property
    def _scale(self) -> float:
        return max(self.distances, default=1.0)

    def realise(self, seed: int = 0) -> np.ndarray:
        """Positions that realise every desired distance, centred at the origin.

        The complete graph is embedded by classical multidimensional scaling, which also
        decides embeddability exactly (the centred Gram matrix must be positive
        semi-definite with rank <= 3). Any other graph is solved by Levenberg-Marquardt
        (MINPACK through ``scipy.optimize.least_squares``) on the squared-length residuals,
        from these starts in turn until one converges:

        1. trilateration with backtracking (branch and prune), when the graph has an order
           in which every vertex after a seed triangle has >= 3 earlier neighbours (every
           Henneberg type-1 graph has one; the first three seed triangles are tried); of
           the two mirror positions of a vertex, the one farther from the vertices already
           placed is tried first;
        2. the MDS embedding of the shortest-path completion of the distances;
        3. ``seed``-ed random starts.

        Both 1 and 2 favour the most spread-out of several realisations (the unfolded shape).
        A candidate is accepted when every edge length is within ``1e-9 * max d_ij`` of its
        desired value. For a graph that is not complete the search is local (the problem is
        NP-hard in general): it can fail on realisable distances, and says so.

        A graph that is not globally rigid has several non-congruent realisations; this
        returns one of them (deterministic for a given seed). A flexible graph has a
        continuum of them.

        Args:
            seed: seed of the random starts.

        Returns:
            Positions (n, 3), m, with mean zero.

        Raises:
            UnrealisableFormationError: no realisation was found; the message names the
                conflicting distances (a violated triangle inequality, an impossible
                tetrahedron) or, failing that, the least-squares residual of each edge.
        """
        n, edges, dists = self.n, self.edge_array, self.distance_array
        if n == 1:
            return np.zeros((1, 3))
        if self.num_edges == 0:  # nothing to satisfy: any distinct points will do
            points = np.random.default_rng(seed).normal(size=(n, 3))
            return points - points.mean(axis=0)
        scale = self._scale
        atol = _REALISE_RTOL * scale
        # Work in units of the largest distance, so the tolerances are relative.
        unit = dists / scale

        def accept(p: np.ndarray) -> bool:
            return np.max(np.abs(_edge_length_errors(p, edges, unit))) < _REALISE_RTOL

        if self.is_complete:
            squared = np.zeros((n, n))
            squared[edges[:, 0], edges[:, 1]] = unit**2
            squared += squared.T
            start, eigenvalues = _classical_mds(squared)
            eig_tol = 1e-9 * max(np.max(np.abs(eigenvalues)), 1.0)
            embeddable = eigenvalues[-1] > -eig_tol and (n <= 3 or eigenvalues[3] < eig_tol)
            best = _levenberg_marquardt(start, edges, unit)
            if embeddable and accept(best):
                return scale * (best - best.mean(axis=0))
        if self.is_complete and not embeddable:
            extra = eigenvalues[3:] if n > 3 else eigenvalues[:0]
            note = (
                f"the centred Gram matrix of the distances has eigenvalues {_format_values(eigenvalues)} "
                f"(in units of the largest distance squared): "
                + (
                    "a negative one means no Euclidean embedding"
                    if eigenvalues[-1] <= -eig_tol
                    else f"{int(np.sum(extra >= eig_tol))} positive beyond the third mean it needs "
                    "more than 3 dimensions"
                )
            )
            raise UnrealisableFormationError(self._conflict_message(scale * best, atol, note))

        def starts() -> Iterable[np.ndarray]:
            neighbours = [set(v) for v in self.neighbours]
            lookup = dict(zip(self.edges, unit.tolist(), strict=True))
            for order in _trilateration_orders(neighbours):
                placed = _trilaterate(order, neighbours, lookup)
                if placed is not None:
                    yield placed
                    break
            yield _classical_mds(_shortest_path_lengths(n, edges, unit) ** 2)[0]
            rng = np.random.default_rng(seed)
            spread = 0.5 * max(n, 2) ** (1.0 / 3.0)
            for _ in range(_NUM_RANDOM_STARTS):
                yield rng.normal(scale=spread, size=(n, 3))

        best, best_err = None, np.inf
        for start in starts():
            candidate = _levenberg_marquardt(start, edges, unit)
            if accept(candidate):
                return scale * (candidate - candidate.mean(axis=0))
            err = np.max(np.abs(_edge_length_errors(candidate, edges, unit)))
            if err < best_err:
                best, best_err = candidate, err
        raise UnrealisableFormationError(self._conflict_message(scale * best, atol))

    def _conflict_message(self, best: np.ndarray, atol: float, gram_note: str | None = None) -> str:
        """Explain why the distances cannot be realised; ``best`` is the least-squares attempt.

        ``gram_note`` is the MDS verdict for a complete graph (a proof of non-embeddability);
        without it, a clean triangle/tetrahedron check only means the search found nothing.
        """
        edges, dists = self.edge_array, self.distance_array
        lookup = {e: d for e, d in zip(self.edges, self.distances, strict=True)}
        adjacency = self.adjacency
        problems: list[str] = []
        for i, j, k in _enumerate_cliques(adjacency, 3):
            sides = {(i, j): lookup[(i, j)], (i, k): lookup[(i, k)], (j, k): lookup[(j, k)]}
            (long_edge, longest), *short = sorted(sides.items(), key=lambda kv: -kv[1])
            if longest > short[0][1] + short[1][1] + atol:
                problems.append(
                    f"triangle {i}-{j}-{k} violates the triangle inequality: "
                    f"d{_pair(long_edge)} = {longest:.6g} m > "
                    f"d{_pair(short[0][0])} + d{_pair(short[1][0])} = "
                    f"{short[0][1]:.6g} + {short[1][1]:.6g} m"
                )
        if not problems:
            cliques = _enumerate_cliques(adjacency, 4)
            if len(cliques):
                cm_dets = self._cayley_menger(cliques)
                scale6 = self._scale**6
                for quad, det in zip(cliques, cm_dets, strict=True):
                    if det < -1e-9 * scale6:
                        pairs = itertools.combinations(quad.tolist(), 2)
                        named = ", ".join(f"d{_pair(p)} = {lookup[p]:.6g} m" for p in pairs)
                        problems.append(
                            f"tetrahedron {'-'.join(str(v) for v in quad)} has impossible edge "
                            f"lengths (Cayley-Menger determinant {det:.3g} < 0, i.e. negative "
                            f"squared volume): {named}"
                        )
        head = f"the desired distances of this {self.n}-vehicle formation cannot be realised in 3D"
        if problems:
            extra = len(problems) - _MAX_LISTED
            listed = "; ".join(problems[:_MAX_LISTED]) + (f"; and {extra} more" if extra > 0 else "")
            return f"{head}: {listed}"
        errors = _edge_length_errors(best, edges, dists)
        order = np.argsort(-np.abs(errors), kind="stable")
        worst = ", ".join(
            f"{_pair(self.edges[e])}: realised {dists[e] + errors[e]:.6g} m vs desired {dists[e]:.6g} m "
            f"(residual {errors[e]:+.3g} m)"
            for e in order[: 2 * _MAX_LISTED]
        )
        if gram_note is not None:
            return (
                f"{head}: every triangle and tetrahedron is consistent, but {gram_note}; the best "
                f"least-squares fit leaves these edge residuals (worst first): {worst}"
            )
        return (
            f"no 3D realisation of the desired distances of this {self.n}-vehicle formation was found: "
            "every triangle and tetrahedron of the graph is consistent, but the local search "
            "(trilateration, then Levenberg-Marquardt from several starts) failed, so the distances "
            "may still be realisable (pass a known realisation to validate(positions)); the best "
            f"least-squares fit leaves these edge residuals (worst first): {worst}"
        )

    def _cayley_menger(self, cliques: np.ndarray) -> np.ndarray:
        """Cayley-Menger determinants (K,) of 4-cliques (K, 4); ``288 V^2`` of each tetrahedron."""
        lookup = {e: d for e, d in zip(self.edges, self.distances, strict=True)}
        cm = np.ones((len(cliques), 5, 5))
        cm[:, 0, 0] = 0.0
        for a, b in itertools.product(range(4), repeat=2):
            if a == b:
                cm[:, a + 1, b + 1] = 0.0
            else:
                cm[:, a + 1, b + 1] = [lookup[(min(q[a], q[b]), max(q[a], q[b]))] ** 2 for q in cliques.tolist()]
        return np.linalg.det(cm)

    # ------------------------------------------------------------------ validation

    def validate(
        self, positions: np.ndarray | None = None, *, tol: float = 1e-8, cover_factor: float = 2.0
    ) -> np.ndarray:
        """Check that the formation is realisable, infinitesimally rigid and collision-covered.

        Args:
            positions: the intended reference shape (n, 3), m; ``None`` uses ``realise()``.
                Given positions must reproduce every desired distance to
                ``1e-6 * max d_ij``.
            tol: relative singular-value tolerance of the rank test.
            cover_factor: see ``uncovered_pairs``.

        Returns:
            The realisation used (n, 3), m (a copy of ``positions`` when given).

        Raises:
            UnrealisableFormationError: the distances cannot be realised (from ``realise``).
            NonRigidFormationError: the rigidity matrix at the realisation has rank below
                ``required_rank(n)``; the message gives the rank found and needed and
                suggests edges to add. Collinear or coplanar realisations fail here.
            ValueError: ``positions`` has the wrong shape or does not match the distances.

        Warns:
            UncoveredPairWarning: (a ``UserWarning``) for non-neighbours that sit close in
                the reference shape, see ``uncovered_pairs``.
        """
        if positions is None:
            positions = self.realise()
        else:
            positions = np.array(self._check_positions(positions), dtype=np.float64)
            if positions.ndim != 2:
                raise ValueError(f"validate takes one shape (n, 3), got {positions.shape}")
            if self.num_edges:
                errors = _edge_length_errors(positions, self.edge_array, self.distance_array)
                worst = int(np.argmax(np.abs(errors)))
                if abs(errors[worst]) > _POSITIONS_RTOL * self._scale:
                    e = self.edges[worst]
                    raise ValueError(
                        f"positions do not realise the desired distances: edge {_pair(e)} is "
                        f"{self.distances[worst] + errors[worst]:.6g} m long, desired "
                        f"{self.distances[worst]:.6g} m"
                    )
        rank = self.rigidity_rank(positions, tol)
        if rank < self.required_rank:
            raise NonRigidFormationError(self._non_rigid_message(positions, rank, tol))
        uncovered = self.uncovered_pairs(positions, cover_factor)
        if uncovered:
            warnings.warn(self._uncovered_message(positions, uncovered), UncoveredPairWarning, stacklevel=2)
        return positions

    def _non_rigid_message(self, positions: np.ndarray, rank: int, tol: float) -> str:
        needed = self.required_rank
        head = (
            f"formation graph is not infinitesimally rigid: rigidity matrix rank {rank}, "
            f"needs {_rank_phrase(self.n)} for n = {self.n}"
        )
        suggestions, final_rank = self._rank_raising_pairs(positions, rank, tol)
        parts = [head]
        if suggestions:
            listed = ", ".join(_pair(p) for p in suggestions[:_MAX_LISTED])
            parts.append(f"add edges such as {listed}")
        if final_rank < needed:
            centred = positions - positions.mean(axis=0)
            spread = np.linalg.svd(centred, compute_uv=False)
            dim = int(np.sum(spread > 1e-8 * max(spread[0], 1e-300))) if spread[0] > 0 else 0
            shape = {0: "all coincident", 1: "collinear", 2: "coplanar"}.get(dim, "degenerate")
            parts.append(
                f"the realisation itself is degenerate ({shape}): even with every pair as an "
                f"edge the rank is only {final_rank}"
            )
        return "; ".join(parts)

    def _rank_raising_pairs(self, positions: np.ndarray, rank: int, tol: float) -> tuple[list[tuple[int, int]], int]:
        """Greedily pick non-edges (shortest first) that raise the rigidity rank.

        Returns:
            The chosen pairs and the rank reached with them.
        """
        matrix = self.rigidity_matrix(positions)
        if matrix.shape[0]:
            _, sigma, vt = np.linalg.svd(matrix)
            threshold = tol * sigma[0]
            null = vt[int(np.sum(sigma > threshold)) :].T  # (3n, k), orthonormal
        else:
            null = np.eye(3 * self.n)
        adjacency = self.adjacency
        candidates = [(i, j) for i, j in itertools.combinations(range(self.n), 2) if not adjacency[i, j]]
        candidates.sort(key=lambda p: (np.linalg.norm(positions[p[0]] - positions[p[1]]), p))
        chosen: list[tuple[int, int]] = []
        scale = max(np.max(np.abs(positions - positions.mean(axis=0))), 1e-300)
        for pair in candidates:
            if rank >= self.required_rank:
                break
            row = _rigidity_matrix(positions, np.array([pair])).ravel()
            norm = np.linalg.norm(row)
            if norm <= 1e-12 * scale:
                continue
            proj = null.T @ (row / norm)
            if np.linalg.norm(proj) > 1e-6:
                chosen.append(pair)
                rank += 1
                direction = null @ proj
                direction /= np.linalg.norm(direction)
                null = null - np.outer(direction, direction @ null)
                u, s, _ = np.linalg.svd(null, full_matrices=False)
                null = u[:, s > 0.5]
        return chosen, rank

    def uncovered_pairs(
        self, positions: np.ndarray | None = None, cover_factor: float = 2.0
    ) -> tuple[tuple[int, int], ...]:
        """Non-neighbours that sit close together in the reference shape.

        The distance-only formation law (docs/controller.md §3) keeps only the *edges* near their
        desired lengths. Graphs that are rigid but not globally rigid also admit folded or
        flipped realisations in which two non-neighbours can meet (the 9-edge square pyramid
        collides this way, docs/controller.md §12.2), and nothing in the law keeps them apart.

        This is a **heuristic**, neither necessary nor sufficient: a pair ``(i, j)`` is
        flagged when it is not an edge and ``|p_i - p_j| < cover_factor * min_e d_e`` in
        the reference shape, on the reasoning that pairs which already sit within a couple
        of edge lengths are the ones a fold can bring together. It does not enumerate the
        actual alternative realisations. A graph with every pair as an edge (complete)
        never warns.

        Args:
            positions: reference shape (n, 3), m; ``None`` uses ``realise()``.
            cover_factor: multiple of the shortest desired distance, > 0.

        Returns:
            Sorted pairs ``(i, j)``, ``i < j``; empty when every close pair is an edge.
        """
        if cover_factor <= 0:
            raise ValueError(f"cover_factor must be > 0, got {cover_factor}")
        if positions is None:
            positions = self.realise()
        positions = self._check_positions(positions)
        if positions.ndim != 2:
            raise ValueError(f"uncovered_pairs takes one shape (n, 3), got {positions.shape}")
        if self.num_edges == 0:
            return tuple(itertools.combinations(range(self.n), 2))
        limit = cover_factor * min(self.distances) * (1.0 - _COVER_RTOL)
        distance = np.linalg.norm(positions[:, None, :] - positions[None, :, :], axis=-1)
        close = (distance < limit) & ~self.adjacency
        i, j = np.nonzero(np.triu(close, k=1))
        return tuple(zip(i.tolist(), j.tolist(), strict=True))

    def _uncovered_message(self, positions: np.ndarray, pairs: Sequence[tuple[int, int]]) -> str:
        def gap(p: tuple[int, int]) -> str:
            return f"{np.linalg.norm(positions[p[0]] - positions[p[1]]):.2f} m"

        why = "the distance-only law does not protect them against collision (docs/controller.md §3)"
        if len(pairs) == 1:
            ((i, j),) = pairs
            return (
                f"vehicles {i} and {j} (0-based) are not neighbours but sit {gap((i, j))} apart "
                f"in the reference shape; {why}; add the edge {_pair((i, j))}"
            )
        listed = ", ".join(f"{i} and {j} ({gap((i, j))})" for i, j in pairs[: 2 * _MAX_LISTED])
        extra = len(pairs) - 2 * _MAX_LISTED
        more = f" and {extra} more pairs" if extra > 0 else ""
        return (
            f"{len(pairs)} pairs of vehicles (0-based) are not neighbours but sit close in the "
            f"reference shape: {listed}{more}; {why}; add these edges"
        )
