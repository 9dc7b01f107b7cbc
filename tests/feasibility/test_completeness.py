"""The completeness equation: hand-derived matrices, the trivial far-apart case,
a predicted incompleteness, and the sparse field assembly against an independent
dense per-neighbourhood assembly."""
from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import SCENARIOS

from planner import load_scenario
from planner.cli import main
from planner.feasibility.completeness import build_system, predict, solve_system
from planner.model.generate import PRESETS, GenerateSettings, generate, positioners_for
from planner.model.geometry import inverse_kinematics, tip_jacobian
from planner.model.neighbours import neighbour_graph
from planner.potential.apf import FieldSettings, build_field, evaluate, pair_geometry, repulsion

L1, L2, L3 = 1.0, 0.05, 0.03


def two_field(gap_mm, repulsion_kind="tip", D=8.0, d=5.0):
    """Two adjacent MOONS positioners whose target tips are ``gap_mm`` apart."""
    pos = positioners_for(PRESETS["moons"], np.array([[0.0, 0.0], [25.0, 0.0]]))
    tips = np.array([[12.5 - gap_mm / 2, 8.0], [12.5 + gap_mm / 2, 8.0]])
    ik = inverse_kinematics(pos, tips)
    assert ik.allowed[:, 0].all()
    goal_q = ik.q[:, 0]
    fs = FieldSettings(field="capf", repulsion=repulsion_kind, lambda1=L1, lambda2=L2,
                       lambda3=L3, D=D, d=d)
    return build_field(pos, neighbour_graph(pos), goal_q, fs), tips


def test_two_positioner_matrix_equals_hand_derivation():
    fld, g = two_field(6.0)
    sysm = build_system(fld)
    lb2 = 17.0**2
    lam = np.block([[2 * L1 / lb2 * np.eye(2), 2 * L3 / lb2 * np.eye(2)],
                    [2 * L3 / lb2 * np.eye(2), 2 * L1 / lb2 * np.eye(2)]])
    # Repulsive force on 0: -2 lambda2 omega Q(p0, p1), Q(a, b) = (a - b)/(|a - b|^2 - d^2)^2
    v = g[0] - g[1]                       # (-6, 0)
    s = v @ v - 25.0                      # 11
    omega = 64.0 - 25.0                   # 39
    m = np.eye(2) / s**2 - 4 * np.outer(v, v) / s**3
    w = -2 * L2 * omega
    gamma = np.block([[w * m, -w * m], [-w * m, w * m]])
    np.testing.assert_allclose(sysm.lam.toarray(), lam, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(sysm.gamma.toarray(), gamma, rtol=1e-9, atol=1e-12)
    force0 = w * v / s**2
    np.testing.assert_allclose(sysm.rhs, -np.concatenate([force0, -force0]), rtol=1e-9, atol=1e-12)
    # Theta: (Lambda + Gamma) x + Theta = 0 at x = g + delta.
    x = np.linalg.solve(lam + gamma, -sysm.theta)
    delta = np.linalg.solve(lam + gamma, sysm.rhs)
    np.testing.assert_allclose(x, g.ravel() + delta, atol=1e-9)
    # The targets repel: the predicted equilibrium moves them apart along x.
    assert delta[0] < 0 < delta[2] and abs(delta[1]) < 1e-12


def test_rhs_is_the_fields_repulsion_at_the_targets():
    for kind in ("tip", "capsule"):
        fld, _ = two_field(6.0, kind)
        sysm = build_system(fld)
        ev = evaluate(fld, fld.goal_q)
        rhs = sysm.rhs.reshape(2, 2)
        if kind == "tip":  # tip-space force; the field gives J^T times it
            jt = tip_jacobian(fld.pos, fld.goal_q)
            rhs = np.einsum("nxj,nx->nj", jt, rhs)
        np.testing.assert_allclose(-rhs, ev.repel, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("kind", ["tip", "capsule"])
def test_far_apart_targets_give_the_targets(kind):
    fld, g = two_field(12.0, kind)  # tips 12 mm apart, D = 8 mm: no repulsion
    sysm = build_system(fld)
    assert sysm.gamma.nnz == 0 and not sysm.rhs.any() and len(sysm.active) == 0
    r = solve_system(sysm, fld.pos.ids)
    assert r.complete and np.all(r.displacement == 0)
    if kind == "tip":
        x = np.linalg.solve(sysm.matrix.toarray(), -sysm.theta)
        np.testing.assert_allclose(x, g.ravel(), atol=1e-9)


@pytest.mark.parametrize("kind", ["tip", "capsule"])
def test_targets_inside_each_others_zone_are_predicted_incomplete(kind):
    fld, _ = two_field(6.0, kind)
    r = solve_system(build_system(fld), fld.pos.ids)
    assert not r.complete
    assert {h.centre for h in r.incomplete} == {0, 1}
    assert all(h.displacement_mm > 0.1 for h in r.incomplete)


def _dense_reference(fld):
    """Independent loop-by-loop assembly of Lambda + Gamma and -F(g)."""
    st, pos = fld.settings, fld.pos
    n = pos.n
    a_mat = np.zeros((2 * n, 2 * n))
    rhs = np.zeros(2 * n)
    scale2 = pos.l_beta**2
    jac = tip_jacobian(pos, fld.goal_q)
    blk = lambda i, j: (slice(2 * i, 2 * i + 2), slice(2 * j, 2 * j + 2))  # noqa: E731
    for i in range(n):
        if st.repulsion == "tip":
            a_mat[blk(i, i)] += 2 * st.lambda1 / scale2[i] * np.eye(2)
        else:
            a_mat[blk(i, i)] += 2 * st.lambda1 * fld.metric[i]
    for i, j in fld.coop_pairs:
        for x, y in ((i, j), (j, i)):
            coupling = np.eye(2) if st.repulsion == "tip" else jac[x].T @ jac[y]
            a_mat[blk(x, y)] += 2 * st.lambda3 * coupling / scale2[y]
    geo = pair_geometry(fld, fld.goal_q)
    for k, (i, j) in enumerate(fld.pairs):
        d, D = fld.d[k], fld.D[k]
        if st.repulsion == "tip":
            v = fld.goal[i] - fld.goal[j]
            r = np.linalg.norm(v)
            if not d < r < D:
                continue
            s = r**2 - d**2
            w = -2 * st.lambda2 * (D**2 - d**2)
            m = np.eye(2) / s**2 - 4 * np.outer(v, v) / s**3
            for x, y, sign in ((i, i, 1), (i, j, -1), (j, j, 1), (j, i, -1)):
                a_mat[blk(x, y)] += sign * w * m
            rhs[2 * i:2 * i + 2] -= w * v / s**2
            rhs[2 * j:2 * j + 2] += w * v / s**2
        else:
            r = geo.r[k]
            if not d < r < D:
                continue
            _, slope = repulsion(np.array(r), np.array(d), np.array(D))
            h = 1e-7
            curv = (repulsion(np.array(r + h), np.array(d), np.array(D))[1]
                    - repulsion(np.array(r - h), np.array(d), np.array(D))[1]) / (2 * h)
            ai, aj = geo.dr_i[k], geo.dr_j[k]
            for x, ax in ((i, ai), (j, aj)):
                for y, ay in ((i, ai), (j, aj)):
                    a_mat[blk(x, y)] += st.lambda2 * curv * np.outer(ax, ay)
                rhs[2 * x:2 * x + 2] -= st.lambda2 * slope * ax
    return a_mat, rhs


@pytest.mark.parametrize("kind", ["tip", "capsule"])
def test_sparse_assembly_equals_dense_reference(kind):
    s = generate(GenerateSettings(preset="moons", n=40, seed=5, start="random"))
    # A wide zone so that many target pairs repel.
    fs = FieldSettings(field="capf", repulsion=kind, D=12.0 if kind == "tip" else 9.0, d=5.0)
    from planner.feasibility.check import check
    fld = build_field(s.positioners, neighbour_graph(s.positioners), check(s).end_pose, fs)
    sysm = build_system(fld)
    assert len(sysm.active) >= 5
    dense, rhs = _dense_reference(fld)
    np.testing.assert_allclose(sysm.matrix.toarray(), dense, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(sysm.rhs, rhs, rtol=1e-6, atol=1e-12)
    # Each neighbourhood's local system is its block of the field matrix.
    r = solve_system(sysm, s.positioners.ids)
    h = max(r.neighbourhoods, key=lambda h: len(h.members))
    members = [int(np.flatnonzero(s.positioners.ids == m)[0]) for m in h.members]
    dof = np.ravel([[2 * m, 2 * m + 1] for m in members])
    local = np.linalg.solve(dense[np.ix_(dof, dof)], rhs[dof]).reshape(-1, 2)
    if kind == "capsule":
        local = np.einsum("nxj,nj->nx", sysm.jacobian[members], local)
    assert h.local_displacement_mm == pytest.approx(np.linalg.norm(local, axis=1).max(),
                                                    rel=1e-8, abs=1e-12)


def test_bundled_hard_cases_are_predicted_complete():
    for name in ("swap-2", "headon-2", "contention-7"):
        assert predict(load_scenario(SCENARIOS / f"{name}.json")).complete


def test_cli_check_completeness_json(capsys):
    path = SCENARIOS / "moons-batch1-0052.json"
    assert main(["check", str(path), "--completeness", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    c = doc["completeness"]
    assert c["complete_predicted"] is False and c["incomplete_neighbourhoods"] > 0
    first = c["neighbourhoods"][0]
    assert set(first) >= {"centre", "members", "displacement_mm"}
    assert first["centre"] in first["members"]
    assert max(first["displacement_mm"], first["local_displacement_mm"]) > 0.1
