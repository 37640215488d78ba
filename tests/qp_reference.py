"""An exact 2-D solver of the CBF-QP, used as the test oracle.

min 1/2 ||u - u_nom||^2  s.t.  A u >= b,  ||u|| <= v_max.
The optimum of this convex problem is the nearest feasible point among the
KKT candidates: u_nom, its projections on each line and on the circle, the
pairwise line intersections and the line-circle intersections.
"""

import itertools

import numpy as np


def _feasible(u, A, b, v_max, tol):
    return np.linalg.norm(u) <= v_max + tol and np.all(A @ u >= b - tol * (1 + np.abs(b)))


def exact_cbf_qp(u_nom, A, b, v_max, tol=1e-9):
    """The exact minimiser, or None when infeasible."""
    u_nom = np.asarray(u_nom, float)
    A = np.asarray(A, float).reshape(-1, 2)
    b = np.asarray(b, float).reshape(-1)
    cands = [u_nom]
    n_nom = np.linalg.norm(u_nom)
    if n_nom > 0:
        cands.append(u_nom * (v_max / n_nom))
    lines = [(a, bj) for a, bj in zip(A, b, strict=True) if a @ a > 1e-18]
    for a, bj in lines:
        cands.append(u_nom + (bj - a @ u_nom) / (a @ a) * a)
        # line-circle intersections
        p0 = bj / (a @ a) * a
        d = np.array([-a[1], a[0]]) / np.linalg.norm(a)
        r2 = v_max**2 - p0 @ p0
        if r2 >= 0:
            s = np.sqrt(r2)
            cands.extend([p0 + s * d, p0 - s * d])
    for (a1, b1), (a2, b2) in itertools.combinations(lines, 2):
        M = np.array([a1, a2])
        if abs(np.linalg.det(M)) > 1e-12:
            cands.append(np.linalg.solve(M, [b1, b2]))
    best, best_cost = None, np.inf
    for u in cands:
        if _feasible(u, A, b, v_max, tol):
            c = float(np.sum((u - u_nom) ** 2))
            if c < best_cost:
                best, best_cost = u, c
    return best
