"""Potential fields: analytic gradients against finite differences (both repulsion
variants, both attractions), the repulsion's sign, and the cooperative law."""
from __future__ import annotations

import numpy as np
import pytest

from planner.model.generate import PRESETS, positioners_for
from planner.model.geometry import forward_kinematics, inverse_kinematics, tip_jacobian
from planner.model.neighbours import neighbour_graph
from planner.potential.apf import (
    FieldSettings,
    build_field,
    evaluate,
    pair_geometry,
    potential,
    repulsion,
    saturate,
)

H = 1e-6  # deg


def three_in_contact():
    """Three MOONS positioners in a row with beta arms a few mm apart, so that with
    a wide zone (d = 5, D = 12 mm) every pair is inside it."""
    base = np.array([[0.0, 0.0], [25.0, 0.0], [12.5, 21.65]])
    pos = positioners_for(PRESETS["moons"], base)
    centre = base.mean(axis=0)
    toward = (base - centre) / np.linalg.norm(base - centre, axis=1, keepdims=True)
    rot = np.array([[0.96, -0.28], [0.28, 0.96]])  # break the symmetry a little
    tips = centre + 4.5 * toward @ rot.T
    ik = inverse_kinematics(pos, tips)
    q = ik.q[:, 0]
    goal_q = q + np.array([[40.0, -30.0], [-25.0, 20.0], [15.0, 35.0]])
    return pos, q, goal_q


def make_field(repulsion_kind, attraction, field="capf", capture=0.06):
    pos, q, goal_q = three_in_contact()
    fs = FieldSettings(field=field, repulsion=repulsion_kind, attraction=attraction,
                       capture_fraction=capture, D=12.0, d=5.0, lambda2=0.3, lambda3=0.2)
    return build_field(pos, neighbour_graph(pos), goal_q, fs), q


@pytest.mark.parametrize("repulsion_kind", ["capsule", "tip"])
@pytest.mark.parametrize("attraction", ["joint", "tip"])
@pytest.mark.parametrize("field", ["apf", "capf"])
@pytest.mark.parametrize("capture", [0.06, None])
def test_own_gradient_matches_finite_differences(repulsion_kind, attraction, field, capture):
    """d psi_i / d theta_i (= d xi_i / d theta_i: the cooperative term does not
    depend on i's joints) against central differences of the scalar potential."""
    fld, q = make_field(repulsion_kind, attraction, field, capture)
    geo = pair_geometry(fld, q)
    assert np.all((geo.r > fld.d) & (geo.r < fld.D))  # every pair repels here
    ev = evaluate(fld, q)
    for i in range(3):
        for joint in range(2):
            dq = np.zeros_like(q)
            dq[i, joint] = H
            fd = (potential(fld, q + dq, i) - potential(fld, q - dq, i)) / (2 * H)
            assert ev.own[i, joint] == pytest.approx(fd, rel=1e-5, abs=1e-9)
    assert np.abs(ev.repel).max() > 0.1 * np.abs(ev.attract).max()  # repulsion is exercised


@pytest.mark.parametrize("repulsion_kind", ["capsule", "tip"])
def test_cooperative_injection_is_neighbours_gradient_through_own_jacobian(repulsion_kind):
    """The paper's CAPF law injects, into i, d xi_i / d p_j of the cooperative term
    (the gradient of xi_i with respect to each neighbour's tip), mapped through i's
    own Jacobian: coop_i = J_i^T sum_j d xi_i / d p_j. d xi_i / d p_j comes from
    finite differences of xi_i over j's joints, minus the repulsive part."""
    fld, q = make_field(repulsion_kind, "joint")
    apf = build_field(fld.pos, neighbour_graph(fld.pos), fld.goal_q,
                      FieldSettings(**{**fld.settings.__dict__, "field": "apf"}))
    ev = evaluate(fld, q)
    jt = tip_jacobian(fld.pos, q)
    for i in range(3):
        total = np.zeros(2)
        for j in {0, 1, 2} - {i}:
            grad_q = np.zeros(2)
            for joint in range(2):
                dq = np.zeros_like(q)
                dq[j, joint] = H
                plus = potential(fld, q + dq, i) - potential(apf, q + dq, i)
                minus = potential(fld, q - dq, i) - potential(apf, q - dq, i)
                grad_q[joint] = (plus - minus) / (2 * H)
            total += np.linalg.solve(jt[j].T, grad_q)  # d/dp_j = J_j^-T d/dtheta_j
        np.testing.assert_allclose(ev.coop[i], jt[i].T @ total, rtol=1e-5, atol=1e-9)


def test_apf_has_no_cooperative_term():
    fld, q = make_field("capsule", "joint", field="apf")
    assert not evaluate(fld, q).coop.any()


def test_repulsion_value_and_slope():
    d, D = np.array(5.0), np.array(7.0)
    r = np.array([5.01, 5.5, 6.9, 7.0, 9.0])
    value, slope = repulsion(r, d, D)
    assert value[0] > value[1] > value[2] > 0 and value[3] == value[4] == 0
    assert np.all(slope[:3] < 0) and slope[3] == slope[4] == 0
    h = 1e-7
    fd = (repulsion(r[:3] + h, d, D)[0] - repulsion(r[:3] - h, d, D)[0]) / (2 * h)
    np.testing.assert_allclose(slope[:3], fd, rtol=1e-5)


@pytest.mark.parametrize("repulsion_kind", ["capsule", "tip"])
def test_repulsion_pushes_apart(repulsion_kind):
    """A small step against the repulsive gradient increases every close pair's distance
    (the paper's printed term, min(0, ...), would pull them together)."""
    pos, q, _ = three_in_contact()
    _, tip = forward_kinematics(pos, q)
    # Goals at the current pose: only the repulsion acts.
    fs = FieldSettings(field="apf", repulsion=repulsion_kind, D=12.0, d=5.0)
    fld = build_field(pos, neighbour_graph(pos), q, fs)
    ev = evaluate(fld, q)
    r0 = pair_geometry(fld, q).r
    r1 = pair_geometry(fld, q - 1e-3 * ev.total / np.abs(ev.total).max()).r
    assert np.all(r1 > r0)


def test_saturate_keeps_direction():
    u = np.array([[30.0, 10.0], [1.0, -50.0], [2.0, 3.0]])
    v = saturate(u, np.array([[15.0, 20.0]] * 3))
    np.testing.assert_allclose(v, [[15.0, 5.0], [0.4, -20.0], [2.0, 3.0]])


def test_bad_field_settings():
    from planner import SettingsError
    for kwargs in ({"field": "xyz"}, {"repulsion": "elbow"}, {"lambda1": 0.0},
                   {"lambda3": -1.0}, {"D": 3.0, "d": 4.0}, {"capture_fraction": 0.0}):
        with pytest.raises(SettingsError):
            FieldSettings(**kwargs)
