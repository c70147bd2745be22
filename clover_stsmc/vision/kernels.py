"""The pose estimator's per-frame arithmetic around OpenCV's calls, compiled (clover_stsmc/_jit.py).

Each frame's pose went through some 60 small numpy calls (undistortion, residuals, the sigma's
Jacobian and its 6x6 inverse): microseconds of work each, dominated by the calls themselves
(docs/notes/cpu-budget.md, "CPU budget"). Here they are loops over the frame's few dozen corners. The
results equal the numpy ones to rounding (the order of the sums differs); `undistort` is
OpenCV's own iteration (cv::undistortPoints, plumb_bob / rational / thin prism without tilt),
to the bit.

Every kernel here is called by warm_up() with the types the estimator passes (float64, C order),
which Node._warm_up calls before a flight's loop starts (tests/test_node_process.py checks no
kernel is first called in flight).
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import njit

UNDISTORT_ITERATIONS = 40  # the estimator's criteria for cv2.undistortPoints (camera.py)
UNDISTORT_EPS = 1e-10


@njit
def undistort(px, fx, fy, cx, cy, k, max_count, eps):
    """(N, 2) pixels -> (N, 2) normalized coordinates: cv::undistortPoints (OpenCV 5's, a damped
    fixed-point iteration: a step that raises the reprojection error is not taken and halves the
    next) with no R and no P, TermCriteria COUNT + EPS, `k` OpenCV's 14 coefficients
    zero-padded with no tilt (k[12] = k[13] = 0): per point the same operations in the same
    order, so the same bits (the estimator checks that against the installed OpenCV before it
    uses this: _undistort_args). All points step together, each frozen from the iteration OpenCV
    stops it at (its error below eps, or a negative icdist, which OpenCV answers with the
    distorted point), so the loop over the points has no early exit and runs four to a vector
    instruction: 13 us for 100 points against 36 point by point and 55 in OpenCV."""
    n = px.shape[0]
    ifx = 1.0 / fx
    ify = 1.0 / fy
    k0, k1, k2, k3, k4, k5, k6, k7 = k[0], k[1], k[2], k[3], k[4], k[5], k[6], k[7]
    k8, k9, k10, k11 = k[8], k[9], k[10], k[11]
    U, V, X0, Y0, X, Y = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    alpha, prev = np.empty(n), np.empty(n)
    active = np.empty(n, dtype=np.bool_)
    for i in range(n):
        U[i] = px[i, 0]
        V[i] = px[i, 1]
        X0[i] = X[i] = (U[i] - cx) * ifx
        Y0[i] = Y[i] = (V[i] - cy) * ify
        alpha[i] = 1.0
        prev[i] = np.inf
        active[i] = True
    for _ in range(max_count):
        n_active = 0
        for i in range(n):
            x, y, x0, y0, u, v, al = X[i], Y[i], X0[i], Y0[i], U[i], V[i], alpha[i]
            r2 = x * x + y * y
            icdist = (1 + ((k7 * r2 + k6) * r2 + k5) * r2) / (1 + ((k4 * r2 + k1) * r2 + k0) * r2)
            delta_x = 2 * k2 * x * y + k3 * (r2 + 2 * x * x) + k8 * r2 + k9 * r2 * r2
            delta_y = k2 * (r2 + 2 * y * y) + 2 * k3 * x * y + k10 * r2 + k11 * r2 * r2
            new_x = (1.0 - al) * x + al * (x0 - delta_x) * icdist
            new_y = (1.0 - al) * y + al * (y0 - delta_y) * icdist
            r2 = new_x * new_x + new_y * new_y
            r4 = r2 * r2
            r6 = r4 * r2
            a1 = 2 * new_x * new_y
            a2 = r2 + 2 * new_x * new_x
            a3 = r2 + 2 * new_y * new_y
            cdist = 1 + k0 * r2 + k1 * r4 + k4 * r6
            icdist2 = 1.0 / (1 + k5 * r2 + k6 * r4 + k7 * r6)
            xd0 = new_x * cdist * icdist2 + k2 * a1 + k3 * a2 + k8 * r2 + k9 * r4
            yd0 = new_y * cdist * icdist2 + k2 * a3 + k3 * a1 + k10 * r2 + k11 * r4
            dx = xd0 * fx + cx - u
            dy = yd0 * fy + cy - v
            error = math.sqrt(dx * dx + dy * dy)
            neg = icdist < 0
            worse = error > prev[i]
            a = active[i]
            X[i] = (x0 if neg else (x if worse else new_x)) if a else x
            Y[i] = (y0 if neg else (y if worse else new_y)) if a else y
            alpha[i] = (0.5 * al if worse else al) if a else al
            prev[i] = error if a else prev[i]
            still = a and not neg and not error < eps
            active[i] = still
            n_active += still
        if n_active == 0:
            break
    out = np.empty((n, 2))
    for i in range(n):
        out[i, 0] = X[i]
        out[i, 1] = Y[i]
    return out


@njit
def residuals(obj, img, R, t, f):
    """Squared reprojection errors in pixels of the (M, 4, 3) map corners `obj` against the
    (M, 4, 2) normalized image corners `img` under the camera pose (R, t): (M, 4) squared errors,
    the (M*4, 3) points in the camera, each marker's mean squared error (M,), the index of the
    largest, and the RMS over all corners."""
    m = obj.shape[0]
    sq = np.empty((m, 4))
    pc = np.empty((m * 4, 3))
    per = np.empty(m)
    worst = 0
    total = 0.0
    for a in range(m):
        s = 0.0
        for c in range(4):
            X, Y, Z = obj[a, c, 0], obj[a, c, 1], obj[a, c, 2]
            px = X * R[0, 0] + Y * R[0, 1] + Z * R[0, 2] + t[0]
            py = X * R[1, 0] + Y * R[1, 1] + Z * R[1, 2] + t[1]
            pz = X * R[2, 0] + Y * R[2, 1] + Z * R[2, 2] + t[2]
            r = 4 * a + c
            pc[r, 0], pc[r, 1], pc[r, 2] = px, py, pz
            du = (px / pz - img[a, c, 0]) * f
            dv = (py / pz - img[a, c, 1]) * f
            e = du * du + dv * dv
            sq[a, c] = e
            s += e
        per[a] = s / 4.0
        total += s
        if per[a] > per[worst]:
            worst = a
    return sq, pc, per, worst, math.sqrt(total / (4 * m))


@njit
def track_gate(centres, img, R, t, reach_m):
    """While tracking: which of the markers (their (M, 3) map centres, their (M, 4, 2) normalized
    image corners) are near where the last camera pose (R, t) puts them, give or take reach_m."""
    m = centres.shape[0]
    near = np.empty(m, dtype=np.bool_)
    for a in range(m):
        X, Y, Z = centres[a, 0], centres[a, 1], centres[a, 2]
        cx = X * R[0, 0] + Y * R[0, 1] + Z * R[0, 2] + t[0]
        cy = X * R[1, 0] + Y * R[1, 1] + Z * R[1, 2] + t[1]
        cz = X * R[2, 0] + Y * R[2, 1] + Z * R[2, 2] + t[2]
        if not cz > 0.05:
            near[a] = False
            continue
        ox = 0.25 * (((img[a, 0, 0] + img[a, 1, 0]) + img[a, 2, 0]) + img[a, 3, 0]) - cx / cz
        oy = 0.25 * (((img[a, 0, 1] + img[a, 1, 1]) + img[a, 2, 1]) + img[a, 3, 1]) - cy / cz
        g = reach_m / cz + 0.02
        near[a] = ox * ox + oy * oy <= g * g
    return near


REFINE_MAX_ITERATIONS = 20  # cv2.solvePnP's SOLVEPNP_ITERATIVE count
REFINE_STEP = 1e-9  # rad and m (normalized coordinates): a step below this is convergence
REFINE_DECREASE = 1e-12  # relative: a cost decrease below this too


@njit
def _sq_error(obj, img, R, t):
    """Sum of squared normalized reprojection errors; inf when a corner is not in front."""
    s = 0.0
    for a in range(obj.shape[0]):
        for c in range(4):
            X, Y, Z = obj[a, c, 0], obj[a, c, 1], obj[a, c, 2]
            pz = X * R[2, 0] + Y * R[2, 1] + Z * R[2, 2] + t[2]
            if not pz > 0.0:
                return math.inf
            du = (X * R[0, 0] + Y * R[0, 1] + Z * R[0, 2] + t[0]) / pz - img[a, c, 0]
            dv = (X * R[1, 0] + Y * R[1, 1] + Z * R[1, 2] + t[1]) / pz - img[a, c, 1]
            s += du * du + dv * dv
    return s


@njit
def _rotate_left(w0, w1, w2, R):
    """exp([w]x) @ R (Rodrigues' formula)."""
    th = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    out = np.empty((3, 3))
    if not th > 0.0:
        out[:] = R
        return out
    k0, k1, k2 = w0 / th, w1 / th, w2 / th
    s, c = math.sin(th), math.cos(th)
    v = 1.0 - c
    E = np.empty((3, 3))
    E[0, 0], E[0, 1], E[0, 2] = c + k0 * k0 * v, k0 * k1 * v - k2 * s, k0 * k2 * v + k1 * s
    E[1, 0], E[1, 1], E[1, 2] = k1 * k0 * v + k2 * s, c + k1 * k1 * v, k1 * k2 * v - k0 * s
    E[2, 0], E[2, 1], E[2, 2] = k2 * k0 * v - k1 * s, k2 * k1 * v + k0 * s, c + k2 * k2 * v
    for i in range(3):
        for j in range(3):
            out[i, j] = E[i, 0] * R[0, j] + E[i, 1] * R[1, j] + E[i, 2] * R[2, j]
    return out


@njit
def refine_pose(obj, img, R0, t0, max_iter, step_tol, decrease_tol):
    """The camera pose (R, t) that minimizes the squared reprojection error of the (M, 4, 3) map
    corners against the (M, 4, 2) normalized image corners, from the seed (R0, t0): what
    cv2.solvePnP(SOLVEPNP_ITERATIVE, useExtrinsicGuess) does for a tracked frame, Levenberg-
    Marquardt (Marquardt's diagonal scaling, lambda x0.1 on a step taken, x10 on one refused),
    here on a left rotation increment (R <- exp([w]x) R) instead of OpenCV's Rodrigues vector.
    Returns (R, t, ok): not ok when the seed puts a corner behind the camera or the normal
    equations are singular. On the 199 tracked frames of the rendered helix it ends at a lower
    cost than OpenCV's call in every one (by 1e-11 to 5e-10 relative; OpenCV stops earlier),
    3 um and 3e-7 apart at most, in 4-5 iterations, 15 us against OpenCV's 80 (a cold core's
    200; docs/notes/cpu-budget.md, "CPU budget")."""
    R = R0.copy()
    t = t0.copy()
    cost = _sq_error(obj, img, R, t)
    if not math.isfinite(cost):
        return R, t, False
    lam = 1e-6
    JtJ = np.empty((6, 6))
    Jtr = np.empty(6)
    A = np.empty((6, 6))
    g = np.empty(6)
    d = np.empty(6)
    tn = np.empty(3)
    it = 0
    while it < max_iter:
        JtJ[:] = 0.0
        Jtr[:] = 0.0
        for a in range(obj.shape[0]):
            for c in range(4):
                X, Y, Z = obj[a, c, 0], obj[a, c, 1], obj[a, c, 2]
                qx = X * R[0, 0] + Y * R[0, 1] + Z * R[0, 2]
                qy = X * R[1, 0] + Y * R[1, 1] + Z * R[1, 2]
                qz = X * R[2, 0] + Y * R[2, 1] + Z * R[2, 2]
                iz = 1.0 / (qz + t[2])
                u = (qx + t[0]) * iz
                v = (qy + t[1]) * iz
                ru = u - img[a, c, 0]
                rv = v - img[a, c, 1]
                # d(point)/dw = -[q]x, d(point)/dt = I; du/d(point) = iz (1, 0, -u), dv = iz (0, 1, -v)
                ju0, ju1, ju2 = -u * iz * qy, iz * (qz + u * qx), -iz * qy
                jv0, jv1, jv2 = -iz * (qz + v * qy), v * iz * qx, iz * qx
                ju = (ju0, ju1, ju2, iz, 0.0, -u * iz)
                jv = (jv0, jv1, jv2, 0.0, iz, -v * iz)
                for i in range(6):
                    Jtr[i] += ju[i] * ru + jv[i] * rv
                    for j in range(i + 1):
                        JtJ[i, j] += ju[i] * ju[j] + jv[i] * jv[j]
        for i in range(6):
            for j in range(i):
                JtJ[j, i] = JtJ[i, j]
        done = False
        while True:
            it += 1
            A[:] = JtJ
            for i in range(6):
                A[i, i] *= 1.0 + lam
                g[i] = -Jtr[i]
            Ai, ok = _inverse(A)
            if not ok:
                return R, t, False
            for i in range(6):
                d[i] = Ai[i, 0] * g[0] + Ai[i, 1] * g[1] + Ai[i, 2] * g[2] + Ai[i, 3] * g[3] + Ai[i, 4] * g[4] \
                    + Ai[i, 5] * g[5]
            step = 0.0
            for i in range(6):
                step = max(step, abs(d[i]))
            Rn = _rotate_left(d[0], d[1], d[2], R)
            tn[0], tn[1], tn[2] = t[0] + d[3], t[1] + d[4], t[2] + d[5]
            cn = _sq_error(obj, img, Rn, tn)
            if cn <= cost:
                done = step < step_tol or cost - cn <= decrease_tol * cost
                R = Rn
                t = tn.copy()
                cost = cn
                lam = max(lam * 0.1, 1e-15)
                break
            lam *= 10.0
            if step < step_tol or it >= max_iter:
                done = True
                break
        if done:
            break
    return R, t, True


@njit
def _inverse(M):
    """Gauss-Jordan with partial pivoting; (inverse, False) when a pivot is 0 (singular, where
    numpy raises LinAlgError)."""
    n = M.shape[0]
    a = M.copy()
    inv = np.eye(n)
    for col in range(n):
        p = col
        for r in range(col + 1, n):
            if abs(a[r, col]) > abs(a[p, col]):
                p = r
        if a[p, col] == 0.0:
            return inv, False
        if p != col:
            for c in range(n):
                a[col, c], a[p, c] = a[p, c], a[col, c]
                inv[col, c], inv[p, c] = inv[p, c], inv[col, c]
        d = 1.0 / a[col, col]
        for c in range(n):
            a[col, c] *= d
            inv[col, c] *= d
        for r in range(n):
            if r != col:
                g = a[r, col]
                if g != 0.0:
                    for c in range(n):
                        a[r, c] -= g * a[col, c]
                        inv[r, c] -= g * inv[col, c]
    return inv, True


@njit
def position_std(pc, img, R, R_mb, t_body, f, known, corner_noise_px, shrink_px):
    """1-sigma (N, E, D) of the body origin. `shrink_px` is the marker shrink in this frame's
    pixels; `img` (M, 4, 2) normalized, `pc` (M*4, 3) the points in the camera; a loop over the
    corners (tests/test_vision_kernels.py holds it to the same model in numpy, to rounding).

    Two corner error sources:

    * independent noise per corner coordinate: the residual's RMS corrected for the
      parameters fitted (4 corners of one marker leave 2 of 8 residuals), floored at
      corner_noise_px, which a residual near zero does not disprove;
    * a common shrink or swell of each marker along its diagonals (threshold and corner
      refinement place all four corners of a square a fraction of a pixel inward together).
      The residual cannot see it; over many markers it averages out of the pose, but one
      marker's size is its only range cue, so it goes straight into the distance. In pixels
      of a 320 px wide frame, scaled with the width.

    Propagated through the Gauss-Newton Jacobian with the camera pose as its centre C and a
    small rotation w (X_cam = R exp(-[w]x) (X - C)), then to the body origin (the camera's
    lever arm turns with w) and to NED. The two figures were fitted against truth on rendered
    frames (one marker at 0.6-2 m, clean and noisy) and on OpenCV's four tutorial photos (each
    marker against OpenCV's board pose); tests/test_vision_faults.py holds both."""
    n = pc.shape[0]
    n_mk = n // 4
    A = np.empty((2 * n, 6))
    uv = np.empty((n, 2))
    for i in range(n):
        iz = 1.0 / pc[i, 2]
        u = pc[i, 0] * iz
        v = pc[i, 1] * iz
        uv[i, 0], uv[i, 1] = u, v
        r0, r1 = 2 * i, 2 * i + 1
        A[r0, 0] = u * v
        A[r0, 1] = -1.0 - u * u
        A[r0, 2] = v
        A[r0, 3] = -iz
        A[r0, 4] = 0.0
        A[r0, 5] = u * iz
        A[r1, 0] = 1.0 + v * v
        A[r1, 1] = -(u * v)
        A[r1, 2] = -u
        A[r1, 3] = 0.0
        A[r1, 4] = -iz
        A[r1, 5] = v * iz
    # Shrink directions (unit, from each marker's centre to its corners) and the residual's
    # independent part, per marker over its 8 residuals.
    sh = np.empty(2 * n)
    ss = 0.0
    for a in range(n_mk):
        mx = ((img[a, 0, 0] + img[a, 1, 0]) + img[a, 2, 0]) + img[a, 3, 0]
        my = ((img[a, 0, 1] + img[a, 1, 1]) + img[a, 2, 1]) + img[a, 3, 1]
        proj = 0.0
        for c in range(4):
            sx = img[a, c, 0] - 0.25 * mx
            sy = img[a, c, 1] - 0.25 * my
            nrm = max(math.sqrt(sx * sx + sy * sy), 1e-12)
            r = 8 * a + 2 * c
            sh[r] = sx / nrm
            sh[r + 1] = sy / nrm
            proj += ((uv[4 * a + c, 0] - img[a, c, 0]) * f) * sh[r] + ((uv[4 * a + c, 1] - img[a, c, 1]) * f) * sh[r + 1]
        proj *= 0.25
        for c in range(4):
            r = 8 * a + 2 * c
            ex = (uv[4 * a + c, 0] - img[a, c, 0]) * f - proj * sh[r]
            ey = (uv[4 * a + c, 1] - img[a, c, 1]) * f - proj * sh[r + 1]
            ss += ex * ex + ey * ey
    dof = 2 * n - (4 if known else 6) - n_mk
    rms = math.sqrt(ss / dof) if dof > 0 else 0.0
    sigma = max(rms, corner_noise_px) / f
    AtA = np.zeros((6, 6))
    for r in range(2 * n):
        for p in range(6):
            ap = A[r, p]
            for q in range(p, 6):
                AtA[p, q] += ap * A[r, q]
    for p in range(6):
        for q in range(p):
            AtA[p, q] = AtA[q, p]
    Ai, ok = _inverse(AtA)
    out = np.empty(3)
    if not ok:
        out[:] = np.inf
        return out
    # B: each marker's shrink through the image Jacobian (n_mk, 6); AB = Ai B^T scaled.
    scale = shrink_px / f
    B = np.zeros((n_mk, 6))
    for a in range(n_mk):
        for r in range(8 * a, 8 * a + 8):
            s = sh[r]
            for p in range(6):
                B[a, p] += s * A[r, p]
    AB = np.zeros((6, n_mk))
    for p in range(6):
        for a in range(n_mk):
            acc = 0.0
            for q in range(6):
                acc += Ai[p, q] * B[a, q]
            AB[p, a] = acc * scale
    s2 = sigma * sigma
    cov = np.empty((6, 6))
    for p in range(6):
        for q in range(6):
            acc = 0.0
            for a in range(n_mk):
                acc += AB[p, a] * AB[q, a]
            cov[p, q] = s2 * Ai[p, q] + acc
    # Body origin = C - a with a = R_mb t_body turning with w; map -> NED (x, y swapped, z
    # negated); the map's parameters -> the camera's (G diag(R, R)^T).
    ax = R_mb[0, 0] * t_body[0] + R_mb[0, 1] * t_body[1] + R_mb[0, 2] * t_body[2]
    ay = R_mb[1, 0] * t_body[0] + R_mb[1, 1] * t_body[1] + R_mb[1, 2] * t_body[2]
    az = R_mb[2, 0] * t_body[0] + R_mb[2, 1] * t_body[1] + R_mb[2, 2] * t_body[2]
    G0 = np.array([[az, 0.0, -ax, 0.0, 1.0, 0.0],
                   [0.0, -az, ay, 1.0, 0.0, 0.0],
                   [ay, -ax, 0.0, 0.0, 0.0, -1.0]])
    G = np.empty((3, 6))
    for i in range(3):
        for j in range(3):
            G[i, j] = G0[i, 0] * R[j, 0] + G0[i, 1] * R[j, 1] + G0[i, 2] * R[j, 2]
            G[i, 3 + j] = G0[i, 3] * R[j, 0] + G0[i, 4] * R[j, 1] + G0[i, 5] * R[j, 2]
    for i in range(3):
        acc = 0.0
        for p in range(6):
            gp = 0.0
            for q in range(6):
                gp += G[i, q] * cov[q, p]
            acc += gp * G[i, p]
        out[i] = math.sqrt(max(acc, 0.0))
    return out


def warm_up():
    """Each kernel once with the estimator's argument types (loaded from the cache or compiled)."""
    k = np.zeros(14)
    px = np.array([[100.0, 80.0], [140.0, 80.0], [140.0, 120.0], [100.0, 120.0]])
    img = undistort(px, 166.0, 166.0, 160.0, 120.0, k, UNDISTORT_ITERATIONS, UNDISTORT_EPS).reshape(1, 4, 2)
    obj = np.array([[[-0.1, 0.1, 0.0], [0.1, 0.1, 0.0], [0.1, -0.1, 0.0], [-0.1, -0.1, 0.0]]])
    R, t = np.eye(3), np.array([0.0, 0.0, 1.0])
    _, pc, _, _, _ = residuals(obj, img, R, t, 166.0)
    track_gate(obj[:, 0], img, R, t, 0.2)
    refine_pose(obj, img, R, t, REFINE_MAX_ITERATIONS, REFINE_STEP, REFINE_DECREASE)
    position_std(pc, img, R, R, t, 166.0, False, 0.1, 0.6)
