"""Every number the paper prints for the selector (Section V, Cases 1 and 3), and the Appendix.

ring5 (5-bus, Fig. 5b)                 bidram4 (4-bus, Fig. 4b)

   DG1 <-> DG2 <-> DG3 <-> DG4            DG1 <-> DG2 --> DG3 --> DG4
     \\                      /
      `------> DG5 <-------'
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

import selector
import selector.bounds as B
from selector import methods
from selector.graphs import builtin
from selector.paper import algorithm1, algorithm2, deg, path, path_length
from selector.spectral import phi, phi_sym, pinned_matrix


@pytest.fixture(scope="module")
def ring5():
    return builtin("ring5")


@pytest.fixture(scope="module")
def bidram4():
    return builtin("bidram4")


# -- Case 1: ring5 ------------------------------------------------------------------------------


def test_case1_single_node_path_values(ring5):
    values = {i: path(ring5, [i], set(ring5) - {i}) for i in ring5}
    assert values == {1: 7, 2: 6, 3: 6, 4: 7, 5: math.inf}


def test_case1_second_iteration_from_dg2(ring5):
    inside = {1, 3, 4, 5}  # I after DG2 is pinned
    values = {i: path(ring5, [2, i], inside - {i}) for i in sorted(inside)}
    assert values == {1: 4, 3: 4, 4: 3, 5: 4}


def test_case1_second_iteration_from_dg3(ring5):
    # "if in the first iteration DG3 is selected, then path(...) = 3 and P = {DG1, DG3}"
    inside = {1, 2, 4, 5}
    assert path(ring5, [3, 1], inside - {1}) == 3
    assert algorithm1(ring5, 2, start=[3]).pins == (1, 3)


def test_case1_algorithm1_first_step_scores_and_tie(ring5):
    step = algorithm1(ring5, 1).steps[0]
    # deg - path: every DG but DG5 sends to two others
    assert step.scores == {1: -5.0, 2: -4.0, 3: -4.0, 4: -5.0, 5: -math.inf}
    assert step.tied == (2, 3)
    assert step.chosen == 2  # lowest DG on ties


@pytest.mark.parametrize(
    ("rate", "mu", "expected"),
    [(10.0, 0.025, {(2,), (3,)}), (20.0, 0.05, {(1, 3), (2, 4)})],
)
def test_case1_algorithm2(ring5, rate, mu, expected):
    result, m0 = algorithm2(ring5, rate, g=0.2, c=400.0)
    assert m0 == 1
    assert result.pins in expected
    sel = selector.select(ring5, rate=rate, g=0.2, c=400.0, method="paper")
    assert sel.mu_star == pytest.approx(mu)
    assert sel.pins in expected
    assert set(sel.ties) == expected
    assert sel.phi >= mu


def test_case1_rate20_steps(ring5):
    result, _ = algorithm2(ring5, 20.0)
    assert result.order == (2, 4)
    assert result.steps[1].scores == {1: -2.0, 3: -2.0, 4: 1.0, 5: -2.0}


def test_case1_predicted_rates(ring5):
    # c*phi predicts 18.55 with DG3 pinned and 38.0 with DG1 and DG3 pinned
    # (docs/architecture.md, "The control law")
    assert 400 * phi(ring5, [3]) == pytest.approx(18.55, abs=0.005)
    assert 400 * phi(ring5, [1, 3]) == pytest.approx(38.0, abs=0.005)
    assert phi(ring5, [2]) == pytest.approx(phi(ring5, [3]), rel=1e-12)  # symmetry
    assert phi(ring5, [1, 3]) == pytest.approx(phi(ring5, [2, 4]), rel=1e-12)


def test_case1_dg5_cannot_lead(ring5):
    assert phi(ring5, [5]) == 0.0
    assert path_length(ring5, 5, 1) == math.inf


def test_literal_psd_test_never_passes_with_one_or_two_pins(ring5):
    """Why Algorithm 2's stop test is read as phi >= mu*, not L + gZ - mu* I >= 0."""
    for m in (1, 2):
        for pins in itertools.combinations(ring5, m):
            assert phi_sym(ring5, pins, 0.2) < 0.025


def test_phi_is_min_real_part_and_real(ring5):
    M = pinned_matrix(ring5, [2, 4])
    vals = np.linalg.eigvals(M)
    k = np.argmin(vals.real)
    assert abs(vals[k].imag) < 1e-12
    assert phi(ring5, [2, 4]) == pytest.approx(vals.real.min(), abs=1e-12)


# -- Case 3: bidram4 ----------------------------------------------------------------------------


def test_case3_dg4_cannot_lead(bidram4):
    assert path(bidram4, [4], [1, 2, 3]) == math.inf
    assert phi(bidram4, [4]) == 0.0


def test_case3_path_values_and_choice(bidram4):
    assert path(bidram4, [1], [2, 3, 4]) == 6
    assert path(bidram4, [2], [1, 3, 4]) == 4
    assert algorithm1(bidram4, 1).pins == (2,)
    assert selector.select(bidram4, m=1, method="paper").pins == (2,)


def test_case3_dg1_dg2_same_spectrum(bidram4):
    """The paper prefers DG2, but phi (indeed the whole spectrum) cannot tell DG1 from DG2."""
    e1 = np.sort_complex(np.linalg.eigvals(pinned_matrix(bidram4, [1])))
    e2 = np.sort_complex(np.linalg.eigvals(pinned_matrix(bidram4, [2])))
    np.testing.assert_allclose(e1, e2, atol=1e-9)
    assert round(phi(bidram4, [1]), 4) == round(phi(bidram4, [2]), 4) == 0.0950
    assert phi(bidram4, [1]) == pytest.approx(1.1 - math.sqrt(1.01), rel=1e-9)


def test_degrees(ring5, bidram4):
    assert [deg(ring5, [i]) for i in ring5] == [2, 2, 2, 2, 0]
    assert deg(ring5, [2, 4]) == 4
    assert [deg(bidram4, [i]) for i in bidram4] == [1, 2, 1, 0]


# -- Appendix -----------------------------------------------------------------------------------


def test_layers_are_distances(ring5):
    assert B.layers(ring5, [2]) == ((2,), (1, 3), (4, 5))
    assert B.layers(ring5, [1, 3]) == ((1, 3), (2, 4, 5))


@pytest.mark.parametrize("name", ["ring5", "bidram4"])
def test_printed_upper_bound_is_zero(name):
    G = builtin(name)
    for pins in itertools.chain.from_iterable(
        itertools.combinations(G, m) for m in range(1, len(G))
    ):
        _, up = B.paper_bounds(G, pins)
        assert up == 0.0  # I_-1 is empty, so every pinned d_in is 0


def test_printed_lower_bound_worked_example(ring5):
    # alpha_0 = g - mu (root 0.2); alpha_1 over [[3, 1], [1, 1]] has roots 2 -+ sqrt 2
    lo, _ = B.paper_bounds(ring5, [2], g=0.2)
    assert lo == pytest.approx(0.2)
    lo, _ = B.paper_bounds(ring5, [2], g=1.0)
    assert lo == pytest.approx(2 - math.sqrt(2))


def test_bounds_report_holds(ring5):
    b = selector.select(ring5, m=1, method="paper").bounds
    assert b["upper"] == 0.0 and not b["upper_holds"]
    assert not b["lower_holds"]  # 0.2 > phi = 0.046
    assert b["corrected_lower_holds"]
    assert b["undirected"] is False


def test_corrected_bounds_on_undirected_path():
    G = selector.parse_edgelist("1 2\n2 1\n2 3\n3 2\n3 4\n4 3\n")
    for pins in ([1], [2], [1, 4], [2, 3]):
        lo, up = B.corrected_bounds(G, pins)
        value = phi(G, pins)
        assert lo <= value + 1e-12 and value <= up + 1e-12  # equality when 1_P, 1_I span it
    # m = 1 lower bound is 1 / (N/g + path(P, I))
    lo, _ = B.corrected_bounds(G, [1], g=0.2)
    assert lo == pytest.approx(1 / (4 / 0.2 + path(G, [1], [2, 3, 4])))


def test_select_methods_on_ring5(ring5):
    for name in methods.METHODS:
        sel = selector.select(ring5, m=2, method=name)
        assert len(sel.pins) == 2
        assert sel.rate == pytest.approx(400 * sel.phi)
    assert selector.select(ring5, m=2, method="exact").phi == pytest.approx(0.0950124, abs=1e-7)
