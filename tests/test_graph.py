import numpy as np
import pytest

from nashnet.core.errors import ScenarioError
from nashnet.core.graph import Graph

PAPER = [[2, 1], [3, 2], [4, 3], [5, 4], [1, 5], [1, 2]]


def test_paper_graph_omega():
    g = Graph.from_edges(PAPER)
    assert np.allclose(g.omega, np.array([1, 2, 1, 1, 1]) / 6)
    assert np.allclose(g.omega @ g.Lbar, 0, atol=1e-12)
    assert np.allclose(g.L, np.diag(g.omega) @ g.Lbar)
    assert np.allclose(np.ones(5) @ g.L, 0, atol=1e-12)  # weight-balanced column sums
    assert g.lambda2 > 0


def test_lambda2_is_smallest_positive_eigenvalue_of_Lhat():
    g = Graph.family("complete", 4)
    ev = np.linalg.eigvalsh(g.Lhat)
    assert np.isclose(g.lambda2, sorted(ev)[1])


def test_not_strongly_connected_names_a_pair():
    with pytest.raises(ScenarioError, match="from player 1 to player 3|no directed path"):
        Graph.from_edges([[2, 1], [1, 2], [3, 2]])  # nothing flows out of 3


@pytest.mark.parametrize("bad, msg", [
    ([[1, 1], [2, 1]], "self-loop"),
    ([[2, 1], [2, 1], [1, 2]], "duplicate"),
    ([[0, 1], [1, 0]], "1.."),
    ([[1.5, 2]], "integers"),
    ([], "non-empty"),
])
def test_bad_edge_lists(bad, msg):
    with pytest.raises(ScenarioError, match=msg):
        Graph.from_edges(bad)


@pytest.mark.parametrize("kind", ["cycle", "complete", "ring_chords", "random_strong"])
def test_families_are_strongly_connected(kind):
    g = Graph.family(kind, 7, seed=3)
    g.check_strongly_connected()
    assert g.N == 7 and np.all(g.omega > 0) and np.isclose(g.omega.sum(), 1)


def test_in_and_out_neighbours_follow_the_convention():
    g = Graph.from_edges(PAPER)
    assert sorted(g.in_neighbours(0).tolist()) == [1, 4]  # 1 receives from 2 and 5
    assert sorted(g.out_neighbours(1).tolist()) == [0, 2]  # 2 sends to 1 and 3
