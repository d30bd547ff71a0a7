"""Grasp quality against known answers: antipodal contacts, a closed-form epsilon, units."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cocoa_db.errors import InvalidInput
from cocoa_db.grasp_quality import (QualityConfig, contact_wrenches, force_closure, friction_cone_edges,
                                    grasp_qualities, grasp_quality, wrench_force_closure, wrench_hull_quality)

ANTIPODAL_P = np.array([[0.05, 0.0, 0.0], [-0.05, 0.0, 0.0]])
ANTIPODAL_N = np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])  # inward: the fingers push toward the centre
SOFT = QualityConfig(contact_model="soft", torsion_radius=0.005)


def _cube_contacts(a: float, b: float):
    """12 frictionless contacts on a cube of half-side ``a``, two per face, offset ``b`` along a
    tangent so that each face's pair makes a torque about one axis (see the closed form below)."""
    P, N = [], []
    for s in (1.0, -1.0):
        for t in (1.0, -1.0):
            P.append((s * a, t * b, 0.0))
            N.append((-s, 0.0, 0.0))
            P.append((0.0, s * a, t * b))
            N.append((0.0, -s, 0.0))
            P.append((t * b, 0.0, s * a))
            N.append((0.0, 0.0, -s))
    return np.array(P), np.array(N)


def test_two_antipodal_point_contacts_need_friction():
    # soft fingers (Dex-Net): no closure without friction, closure with it
    assert not force_closure(ANTIPODAL_P, ANTIPODAL_N, 0.0, np.zeros(3), 0.05, SOFT)
    q = grasp_quality(ANTIPODAL_P, ANTIPODAL_N, 0.3, np.zeros(3), 0.05, SOFT)
    assert q.force_closure and q.epsilon > 0 and q.volume > 0
    assert force_closure(ANTIPODAL_P, ANTIPODAL_N, 0.3, np.zeros(3), 0.05, SOFT)
    # its epsilon is set by the torsional friction about the grasp axis: mu * r / L per unit normal force
    assert q.epsilon == pytest.approx(0.3 * 0.005 / 0.05, rel=1e-6)


def test_two_hard_point_contacts_never_resist_torsion_about_their_axis():
    # OpenRAVE's hard contacts: friction or not, nothing resists turning about the line between them
    for mu in (0.0, 0.3, 1.0):
        q = grasp_quality(ANTIPODAL_P, ANTIPODAL_N, mu, np.zeros(3), 0.05)
        assert not q.force_closure and q.epsilon == 0.0
    # two antipodal *patches* (two points each, spread across the axis) do, with friction only
    P = np.array([[0.05, 0, 0.01], [0.05, 0, -0.01], [-0.05, 0, 0.01], [-0.05, 0, -0.01]])
    N = np.repeat(ANTIPODAL_N, 2, axis=0)
    assert not force_closure(P, N, 0.0, np.zeros(3), 0.05)
    assert force_closure(P, N, 0.3, np.zeros(3), 0.05)


@pytest.mark.parametrize("b", [0.3, 0.5, 0.8, 1.5])
def test_epsilon_and_volume_of_a_configuration_known_in_closed_form(b):
    # The 12 wrenches are (+-1, +-s) in three orthogonal 2-D planes (f_x, t_z), (f_y, t_x), (f_z, t_y)
    # with s = b / L. Their hull is the free sum of three rectangles [-1, 1] x [-s, s]: each facet is
    # a1.x1 + a2.x2 + a3.x3 = 1 with a_k in {(+-1, 0), (0, +-1/s)}, at distance 1 / |a|, so
    # epsilon = min(1, s) / sqrt(3); volume = (4 s)^3 * 2! 2! 2! / 6!.
    P, N = _cube_contacts(a=1.0, b=b)
    q = grasp_quality(P, N, 0.0, np.zeros(3), 1.0)
    assert q.force_closure
    assert q.epsilon == pytest.approx(min(1.0, b) / math.sqrt(3), rel=1e-8)
    assert q.volume == pytest.approx((4 * b) ** 3 * 8 / 720, rel=1e-8)


def test_epsilon_is_the_same_in_metres_and_millimetres():
    rng = np.random.default_rng(3)
    P, N = _cube_contacts(a=0.04, b=0.015)
    centre = np.array([0.01, -0.02, 0.005])
    P = P + centre
    for mu in (0.0, 0.4):
        q_m = grasp_quality(P, N, mu, centre, 0.07)
        q_mm = grasp_quality(P * 1000, N, mu, centre * 1000, 70.0)
        assert q_m.force_closure and q_mm.force_closure
        assert q_mm.epsilon == pytest.approx(q_m.epsilon, rel=1e-9)
        assert q_mm.volume == pytest.approx(q_m.volume, rel=1e-9)
    # random contact sets too (closure or not)
    for _ in range(20):
        p = rng.normal(size=(4, 3)) * 0.03
        n = -p / np.linalg.norm(p, axis=1, keepdims=True)
        a = grasp_quality(p, n, 0.5, np.zeros(3), 0.05)
        b = grasp_quality(p * 1000, n, 0.5, np.zeros(3), 50.0)
        assert a.force_closure == b.force_closure
        assert b.epsilon == pytest.approx(a.epsilon, rel=1e-7, abs=1e-12)


def test_fast_force_closure_test_agrees_with_the_hull():
    rng = np.random.default_rng(7)
    agree = 0
    closures = 0
    for _ in range(150):
        k = int(rng.integers(2, 6))
        p = rng.normal(size=(k, 3)) * 0.03
        n = -(p + rng.normal(size=(k, 3)) * 0.01)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        mu = float(rng.uniform(0.0, 0.8))
        w = contact_wrenches(p, n, mu, np.zeros(3), 0.05)
        hull = wrench_hull_quality(w).force_closure
        closures += hull
        agree += hull == wrench_force_closure(w)
    assert agree == 150
    assert 10 < closures < 140  # both verdicts are exercised


def test_friction_cone_edges_and_wrench_layout():
    n = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    e = friction_cone_edges(n, 0.4, 8)
    assert e.shape == (2, 8, 3)
    np.testing.assert_allclose(np.einsum("cej,cj->ce", e, n), 1.0)            # unit normal component
    tangential = e - n[:, None, :]
    np.testing.assert_allclose(np.linalg.norm(tangential, axis=-1), 0.4)       # on the cone
    assert friction_cone_edges(n, 0.0).shape == (2, 1, 3)
    w = contact_wrenches([[0.0, 0.0, 0.1]], [[0.0, 0.0, -1.0]], 0.0, np.zeros(3), 0.1)
    np.testing.assert_allclose(w, [[0, 0, -1, 0, 0, 0]], atol=1e-15)             # through the centre: no torque
    w = contact_wrenches([[0.1, 0.0, 0.0]], [[0.0, 0.0, -1.0]], 0.0, np.zeros(3), 0.05)
    np.testing.assert_allclose(w, [[0, 0, -1, 0, 2.0, 0]], atol=1e-15)           # r x f / L = (0, 0.1, 0) / 0.05


def test_more_friction_never_lowers_epsilon():
    P, N = _cube_contacts(a=0.03, b=0.01)
    eps = [grasp_quality(P[::2], N[::2], mu, np.zeros(3), 0.05).epsilon for mu in (0.1, 0.3, 0.6, 1.0)]
    assert all(b >= a - 1e-12 for a, b in zip(eps, eps[1:]))
    assert eps[-1] > eps[0]


def test_batch_qualities_match_a_loop_and_skip_padding():
    P, N = _cube_contacts(a=0.03, b=0.01)
    Pp = np.full((3, 14, 3), np.nan)
    Np = np.full((3, 14, 3), np.nan)
    Pp[0, :12], Np[0, :12] = P, N
    Pp[1, :2], Np[1, :2] = ANTIPODAL_P, ANTIPODAL_N
    Pp[2, :6], Np[2, :6] = P[::2], N[::2]
    out = grasp_qualities(Pp, Np, [0.0, 0.3, 0.5], np.zeros(3), 0.05)
    for g, (p, n, mu) in enumerate(((P, N, 0.0), (ANTIPODAL_P, ANTIPODAL_N, 0.3), (P[::2], N[::2], 0.5))):
        q = grasp_quality(p, n, mu, np.zeros(3), 0.05)
        assert out["force_closure"][g] == q.force_closure
        assert out["epsilon"][g] == pytest.approx(q.epsilon)
        assert out["volume"][g] == pytest.approx(q.volume)


def test_bad_input_names_the_argument():
    with pytest.raises(InvalidInput, match="normals must be unit"):
        grasp_quality(ANTIPODAL_P, 2 * ANTIPODAL_N, 0.3, np.zeros(3), 0.05)
    with pytest.raises(InvalidInput, match="mu must be"):
        grasp_quality(ANTIPODAL_P, ANTIPODAL_N, -0.1, np.zeros(3), 0.05)
    with pytest.raises(InvalidInput, match="length must be"):
        grasp_quality(ANTIPODAL_P, ANTIPODAL_N, 0.3, np.zeros(3), 0.0)
    with pytest.raises(InvalidInput, match=r"normals must have shape \(2, 3\)"):
        grasp_quality(ANTIPODAL_P, ANTIPODAL_N[:1], 0.3, np.zeros(3), 0.05)
    with pytest.raises(InvalidInput, match="contact_model"):
        QualityConfig(contact_model="sticky")
    with pytest.raises(InvalidInput, match="friction_edges"):
        QualityConfig(friction_edges=2)
