"""The pose estimator's compiled arithmetic (vision/kernels.py) against what it replaced: OpenCV's
undistortPoints to the bit, the numpy residuals, tracking gate and sigma to rounding."""

import math

import cv2
import numpy as np
import pytest

from clover_stsmc.vision import kernels as VK
from clover_stsmc.vision.camera import CameraInfo, clover_camera
from clover_stsmc.vision.estimator import PoseEstimator, _undistort_args
from clover_stsmc.vision.maps import load_map, rot_zyx
from sitl.camera import SyntheticCamera

CMIT = load_map("cmit")


def grid(cam, step=3.7):
    u, v = np.meshgrid(np.arange(-2.0, cam.width + 2.0, step), np.arange(-2.0, cam.height + 2.0, step))
    return np.stack([u.ravel(), v.ravel()], axis=1)


def reference_position_std(est, pc, img, R, err_px, known, R_mb) -> np.ndarray:
    """The sigma's model in numpy, as the estimator computed it before vision/kernels.py (the
    model is described there): what the kernel must give, to rounding."""
    # The Jacobian in the camera's axes: with X_cam = R exp(-[w]x) (X - C), d X_cam / dw =
    # [X_cam]x R and d X_cam / dC = -R, so J = A diag(R, R) with A the image Jacobian of the
    # points in the camera (u = x/z, v = y/z). diag(R, R) is orthogonal: the covariance is
    # worked out with A and turned into the map's axes at the end (G diag(R, R)^T).
    n = len(pc)
    iz = 1.0 / pc[:, 2]
    uv = pc[:, :2] * iz[:, None]
    u, v = uv[:, 0], uv[:, 1]
    A = np.empty((n, 2, 6))
    A[:, 0, 0] = A[:, 1, 1] = u * v
    A[:, 1, 1] *= -1.0
    A[:, 0, 1] = -1.0 - u * u
    A[:, 1, 0] = 1.0 + v * v
    A[:, 0, 2] = v
    A[:, 1, 2] = -u
    A[:, 0, 3] = A[:, 1, 4] = -iz
    A[:, 0, 4] = A[:, 1, 3] = 0.0
    A[:, 0, 5] = u * iz
    A[:, 1, 5] = v * iz
    f = est.cam.K[0, 0]
    n_mk = n // 4
    # Shrink directions: from each marker's centre in the image to its corners, one pixel
    # (/ f) each, over the marker's 8 residuals.
    im = img.reshape(n_mk, 4, 2)
    sh = im - 0.25 * im.sum(axis=1, keepdims=True)
    sh = (sh / np.maximum(np.sqrt((sh * sh).sum(axis=2, keepdims=True)), 1e-12)).reshape(n_mk, 8)
    # The residual's independent part: the shrink it shows is the other term's, not noise.
    res = (uv.reshape(n_mk, 8) - im.reshape(n_mk, 8)) * f
    res -= (0.25 * (res * sh).sum(axis=1))[:, None] * sh
    dof = 2 * n - (4 if known else 6) - n_mk
    rms = math.sqrt(float((res * res).sum()) / dof) if dof > 0 else 0.0
    sigma = max(rms, est.cfg.corner_noise_px) / f
    A = A.reshape(-1, 6)
    try:
        Ai = np.linalg.inv(A.T @ A)
    except np.linalg.LinAlgError:
        return np.full(3, np.inf)
    AB = Ai @ (sh.reshape(-1, 1) * A).reshape(n_mk, 8, 6).sum(axis=1).T * (
        est.cfg.marker_shrink_px_320 * est.cam.width / 320.0 / f)
    cov = sigma * sigma * Ai + AB @ AB.T
    a = R_mb @ est.ext.t_body_m  # body origin = C - a; a turns with w
    G = np.array([[0.0, -a[2], a[1], 1.0, 0.0, 0.0], [a[2], 0.0, -a[0], 0.0, 1.0, 0.0],
                  [-a[1], a[0], 0.0, 0.0, 0.0, 1.0]])[[1, 0, 2]]  # map -> NED: x, y swapped, z negated
    G[2] = -G[2]
    G = np.hstack([G[:, :3] @ R.T, G[:, 3:] @ R.T])  # the map's parameters -> the camera's
    return np.sqrt(np.maximum(((G @ cov) * G).sum(axis=1), 0.0))


@pytest.mark.parametrize("D", [
    None,  # the Clover's 8 (rational)
    [0.1, -0.05, 0.001, -0.002],
    [-0.28, 0.07, 0.0005, 0.0003, -0.008],
    [0.2, -0.1, 0.0, 0.0, 0.0, 0.5, -0.1, 0.0, 0.001, -0.0005, 0.002, 0.0003],  # thin prism
    [0.2, -0.1, 0.0, 0.0, 0.0, 0.5, -0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],  # 14, no tilt
    [-1.2, 0.0, 0.0, 0.0, 0.0],  # icdist < 0 at the corners: OpenCV hands the point back as it is
])
@pytest.mark.parametrize("size", [(320, 240), (640, 480)])
def test_undistort_is_opencvs_to_the_bit(D, size):
    cam = clover_camera(*size)
    if D is not None:
        cam = CameraInfo(cam.width, cam.height, cam.K, np.array(D), "plumb_bob")
    px = grid(cam)
    args = _undistort_args(cam)
    assert args is not None
    got = VK.undistort(px, *args)
    assert np.array_equal(got, cam.undistort_to_normalized(px), equal_nan=True)
    for n in (1, 2, 3, 5):  # the iteration stopped early too, not only converged
        want = cv2.undistortPoints(px.reshape(-1, 1, 2), cam.K, cam.D, None, None, None,
                                   (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, n, 1e-10)).reshape(-1, 2)
        assert np.array_equal(VK.undistort(px, *args[:5], n, args[6]), want, equal_nan=True)


def test_undistort_falls_back_to_opencv_where_the_kernel_does_not_cover_the_model():
    cam = clover_camera()
    assert _undistort_args(CameraInfo(320, 240, cam.K, np.array([0.1, 0.01, 0.0, 0.0]), "equidistant")) is None
    tilted = np.zeros(14)
    tilted[12] = 0.01
    assert _undistort_args(CameraInfo(320, 240, cam.K, tilted, "plumb_bob")) is None
    # and the estimator on it gives OpenCV's own figures
    est = PoseEstimator(CMIT, CameraInfo(320, 240, cam.K, tilted, "plumb_bob"))
    px = grid(est.cam, 20.0)
    assert np.array_equal(est._undistort(px), est.cam.undistort_to_normalized(px))


def test_criteria_match_the_cameras():
    # CameraInfo.undistort_to_normalized's TermCriteria (40 iterations, 1e-10 px) are the kernel's.
    cam = clover_camera()
    px = grid(cam, 11.0)
    a = _undistort_args(cam)
    assert (a[5], a[6]) == (40, 1e-10)
    assert np.array_equal(VK.undistort(px, *a), cam.undistort_to_normalized(px))


def frames(n=12, seed=0):
    cam = clover_camera(320, 240)
    sc = SyntheticCamera(CMIT, cam)
    rng = np.random.default_rng(seed)
    for _ in range(n):
        p = np.array([rng.uniform(2, 7), rng.uniform(2, 7), -rng.uniform(1.0, 3.0)])
        yield sc.render(p, rot_zyx(rng.uniform(-math.pi, math.pi), rng.uniform(-0.15, 0.15),
                                   rng.uniform(-0.15, 0.15)))


def seen_markers(est, n=12, seed=0):
    """(map corners (M, 4, 3), normalized image corners (M, 4, 2)) of each rendered frame that
    shows two map markers or more."""
    for img8 in frames(n, seed):
        corners, ids = est.detect(img8)
        idx = np.array(CMIT.indices(ids.tolist()))
        keep = idx >= 0
        if keep.sum() >= 2:
            yield CMIT.corners()[idx[keep]], est._undistort(corners[keep].reshape(-1, 2)).reshape(-1, 4, 2)


@pytest.mark.parametrize("known_tilt", ["never", "always"])
def test_residuals_gate_and_sigma_equal_the_numpy_ones(known_tilt):
    from clover_stsmc.vision.estimator import EstimatorConfig

    est = PoseEstimator(CMIT, clover_camera(320, 240), cfg=EstimatorConfig(known_tilt=known_tilt))
    f = est.cam.K[0, 0]
    checked = 0
    for obj, img in seen_markers(est):
        sol = est._solve_camera(obj, img, None, (0.02, -0.03))
        assert sol is not None
        R, t, known = sol
        sq, pc, per, worst, err = VK.residuals(obj, img, R, t, f)
        pc_np = obj.reshape(-1, 3) @ R.T + t
        d = (pc_np[:, :2] / pc_np[:, 2:3] - img.reshape(-1, 2)) * f
        sq_np = (d * d).sum(axis=1).reshape(-1, 4)
        assert np.allclose(pc, pc_np, rtol=1e-13, atol=1e-14)
        assert np.allclose(sq, sq_np, rtol=1e-9, atol=1e-18)
        assert worst == int(np.argmax(sq_np.mean(axis=1)))
        assert np.allclose(per, sq_np.mean(axis=1), rtol=1e-9, atol=1e-18)
        assert math.isclose(err, math.sqrt(sq_np.sum() / sq_np.size), rel_tol=1e-9)
        # The tracking gate: a camera pose a little off, a reach that takes some markers and not others.
        centres = obj.mean(axis=1)
        t_off = t + np.array([0.05, -0.03, 0.02])
        for reach in (0.0, 0.05, 0.3):
            c = centres @ R.T + t_off
            cz = c[:, 2]
            ok_z = cz > 0.05
            off = 0.25 * img.sum(axis=1) - c[:, :2] / np.where(ok_z, cz, 1.0)[:, None]
            g = reach / np.maximum(cz, 0.05) + 0.02
            want = ok_z & ((off * off).sum(axis=1) <= g * g)
            assert np.array_equal(VK.track_gate(centres, img, R, t_off, reach), want)
        R_mb, _ = est._body_from_R(R, t)
        std = VK.position_std(pc, img, R, R_mb, est._t_body, float(f), bool(known), est.cfg.corner_noise_px,
                              est.cfg.marker_shrink_px_320 * est.cam.width / 320.0)
        want = reference_position_std(est, pc_np, img, R, err, known, R_mb)
        assert np.allclose(std, want, rtol=1e-11, atol=0), (std, want)
        # One marker alone (the single-marker path's sigma).
        std1 = VK.position_std(np.ascontiguousarray(pc[:4]), np.ascontiguousarray(img[:1]), R, R_mb, est._t_body,
                               float(f), bool(known), est.cfg.corner_noise_px, 0.6)
        assert np.allclose(std1, reference_position_std(est, pc_np[:4], img[:1], R, err, known, R_mb), rtol=1e-9, atol=0)
        checked += 1
    assert checked >= 8


def test_a_singular_jacobian_gives_an_infinite_sigma_as_before():
    pc = np.zeros((4, 3))
    pc[:, 2] = 1.0  # four times the same point: a rank-deficient Jacobian
    img = np.zeros((1, 4, 2))
    std = VK.position_std(pc, img, np.eye(3), np.eye(3), np.zeros(3), 200.0, False, 0.1, 0.6)
    assert np.isinf(std).all()


def _sq_error_np(obj, img, R, t):
    pc = obj.reshape(-1, 3) @ R.T + t
    return float((((pc[:, :2] / pc[:, 2:3]) - img.reshape(-1, 2)) ** 2).sum())


def test_refine_pose_ends_where_opencvs_seeded_solvepnp_does_or_lower():
    """The tracked frame's refinement replaced cv2.solvePnP(SOLVEPNP_ITERATIVE) from a seed: from
    the same seeds (a frame's pose 2-3 deg and 5 cm off, 2 m/s at 40 fps), it must reach OpenCV's
    minimum or a lower one, at the same pose, with every marker and with one alone."""
    est = PoseEstimator(CMIT, clover_camera(320, 240))
    K, D = np.eye(3), np.zeros(0)
    rng = np.random.default_rng(3)
    checked = 0
    for full_obj, full_img in seen_markers(est, 10, seed=1):
        for obj, img in ((full_obj, full_img), (full_obj[:1].copy(), full_img[:1].copy())):
            o, i = np.ascontiguousarray(obj.reshape(-1, 3)), np.ascontiguousarray(img.reshape(-1, 1, 2))
            _, rv, tv = cv2.solvePnP(np.ascontiguousarray(full_obj.reshape(-1, 3)),
                                     np.ascontiguousarray(full_img.reshape(-1, 1, 2)), K, D, flags=cv2.SOLVEPNP_SQPNP)
            axis = rng.normal(size=3)
            w = axis / np.linalg.norm(axis) * math.radians(rng.uniform(2.0, 3.0))
            R0 = cv2.Rodrigues(w)[0] @ cv2.Rodrigues(rv)[0]
            t0 = tv.reshape(3) + rng.normal(size=3) * 0.05 / math.sqrt(3)
            ok, rv_cv, tv_cv = cv2.solvePnP(o, i, K, D, cv2.Rodrigues(R0)[0], t0.reshape(3, 1).copy(), True,
                                            cv2.SOLVEPNP_ITERATIVE)
            R_cv, t_cv = cv2.Rodrigues(rv_cv)[0], tv_cv.reshape(3)
            R, t, ok = VK.refine_pose(obj, img, R0, t0, VK.REFINE_MAX_ITERATIONS, VK.REFINE_STEP, VK.REFINE_DECREASE)
            assert ok
            assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
            c_ours, c_cv = _sq_error_np(obj, img, R, t), _sq_error_np(obj, img, R_cv, t_cv)
            assert c_ours <= c_cv * (1 + 1e-9) + 1e-20, (c_ours, c_cv)
            if len(obj) > 1:  # one square's minimum is shallow in tilt: the cost decides there
                # OpenCV stops earlier from the farther seeds: up to 15 um off its own minimum.
                assert np.abs(t - t_cv).max() < 1e-4 and np.abs(R - R_cv).max() < 1e-4
            checked += 1
    assert checked >= 12


def test_refine_pose_refuses_a_seed_behind_the_camera():
    obj = CMIT.corners()[:2]
    R, t = np.eye(3), np.array([0.0, 0.0, -5.0])  # every corner behind
    img = np.zeros((2, 4, 2))
    _, _, ok = VK.refine_pose(obj, img, R, t, VK.REFINE_MAX_ITERATIONS, VK.REFINE_STEP, VK.REFINE_DECREASE)
    assert not ok
