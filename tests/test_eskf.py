"""ESKF-SLAM (paper Sec. III): models, covariance bookkeeping, consistency, hygiene, weights.

The flights are simulated here, self-contained: IMU at 500 Hz with paper-level noise (gyro
0.02 rad/s, accelerometer 0.1 m/s^2), a down-looking pinhole camera at 60 Hz (640x480, 90 deg) and
marker poses drawn from the covariance that 1 px corner noise gives, sigma^2 (J^T J)^-1 with J the
Jacobian of the 4 projected corners w.r.t. the marker pose (design.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from scipy.stats import chi2

from pcnmpc import _core
from pcnmpc.bench.estimator import benchmark
from pcnmpc.errors import ConfigError
from pcnmpc.estimation.eskf import EskfSettings, EskfStatus, Estimator, make_settings
from pcnmpc.vision.observation import MarkerObservation

G = 9.81
IMU_RATE = 500.0
GYRO_NOISE = 0.02
ACCEL_NOISE = 0.1
CAM_EVERY = 8  # IMU samples per camera frame: 62.5 Hz
FOCAL, CX, CY, WIDTH, HEIGHT = 320.0, 320.0, 240.0, 640.0, 480.0  # 90 deg horizontal FoV
R_BC = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # look: down
P_BC = np.array([0.0, 0.0, -0.05])
TAG = 0.2
TAG_CORNERS = 0.5 * TAG * np.array([[-1, 1, 0], [1, 1, 0], [1, -1, 0], [-1, -1, 0]], dtype=float)
GROUND_MARKERS = np.array([[x, y, 0.0] for x in (-0.7, 0.0, 0.7) for y in (-0.45, 0.45)])
Q_ID = np.array([1.0, 0.0, 0.0, 0.0])


# ------------------------------------------------------------------------------------ maths


def skew(v: np.ndarray) -> np.ndarray:
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack(
        [np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2
    )


def qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, av = a[..., :1], a[..., 1:]
    bw, bv = b[..., :1], b[..., 1:]
    w = aw * bw - np.sum(av * bv, -1, keepdims=True)
    v = aw * bv + bw * av + np.cross(av, bv)
    return np.concatenate([w, v], -1)


def qconj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def qexp(th: np.ndarray) -> np.ndarray:
    a = np.linalg.norm(th, axis=-1, keepdims=True)
    s = np.where(a > 1e-12, np.sin(0.5 * a) / np.maximum(a, 1e-300), 0.5)
    return np.concatenate([np.cos(0.5 * a), s * th], -1)


def qlog(q: np.ndarray) -> np.ndarray:
    q = np.where(q[..., :1] < 0, -q, q)
    v = q[..., 1:]
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    k = np.where(n > 1e-12, 2.0 * np.arctan2(n, q[..., :1]) / np.maximum(n, 1e-300), 2.0)
    return k * v


def rotm(q: np.ndarray) -> np.ndarray:
    w, x, y, z = (q[..., i] for i in range(4))
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def qerr(q_est: np.ndarray, q_true: np.ndarray) -> np.ndarray:
    """Local error Log(q_est^-1 (x) q_true)."""
    return qlog(qmul(qconj(q_est), q_true))


def random_quat(rng: np.random.Generator) -> np.ndarray:
    q = rng.standard_normal(4)
    return q / np.linalg.norm(q)


# ------------------------------------------------------------------------------------ truth


@dataclass
class Flight:
    t: np.ndarray  # (K,) IMU times; camera frames every CAM_EVERY samples
    p: np.ndarray  # (K, 3)
    q: np.ndarray  # (K, 4) body -> world
    v: np.ndarray  # (K, 3) world
    w: np.ndarray  # (K, 3) body
    a: np.ndarray  # (K, 3) world
    gyro: np.ndarray
    accel: np.ndarray
    x0: tuple  # (p, q, v, w) of the initial estimate (initial error drawn from P0)


def _imu_and_start(
    rng: np.random.Generator, t, p, q, v, w, a, s: EskfSettings, p0, q0, v0, w0
) -> Flight:
    R = rotm(q)
    gyro = w + GYRO_NOISE * rng.standard_normal(w.shape)
    accel = np.einsum("kji,kj->ki", R, a + np.array([0.0, 0.0, G]))
    accel += ACCEL_NOISE * rng.standard_normal(accel.shape)
    e = rng.standard_normal(12)
    x0 = (
        p0 - s.initial_position_sigma * e[0:3],
        qmul(q0, qexp(-s.initial_attitude_sigma * e[3:6])),
        v0 - s.initial_velocity_sigma * e[6:9],
        w0 - s.initial_angular_velocity_sigma * e[9:12],
    )
    return Flight(t, p, q, v, w, a, gyro, accel, x0)


def model_flights(seeds: range | list[int], duration: float, s: EskfSettings) -> list[Flight]:
    """Flights drawn from the filter's own process model (white jerk and angular acceleration of
    the densities in ``s``), kept over the markers by a weak deterministic feedback; the initial
    acceleration is drawn from the initial covariance too, so the NEES has its nominal mean.
    All seeds are integrated at once (each with its own random stream)."""
    seeds = list(seeds)
    S = len(seeds)
    rngs = [np.random.default_rng(seed) for seed in seeds]
    dt = 1.0 / IMU_RATE
    n = int(round(duration * IMU_RATE)) + 1
    qa, qw = s.jerk_noise**2, s.angular_acceleration_noise**2
    Qa = qa * np.array(
        [
            [dt**5 / 20, dt**4 / 8, dt**3 / 6],
            [dt**4 / 8, dt**3 / 3, dt**2 / 2],
            [dt**3 / 6, dt**2 / 2, dt],
        ]
    )
    Qw = qw * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    La, Lw = np.linalg.cholesky(Qa), np.linalg.cholesky(Qw)
    lam, lam_q = 1.5, 3.0
    p, v, a, w = (np.zeros((n, S, 3)) for _ in range(4))
    q = np.zeros((n, S, 4))
    yaw_rate = np.zeros(S)
    pa = np.zeros((n, S, 3, 3))
    pw = np.zeros((n, S, 2, 3))
    for j, rng in enumerate(rngs):
        p[0, j] = [rng.uniform(-0.2, 0.2), rng.uniform(-0.1, 0.1), 1.0]
        a[0, j] = s.initial_acceleration_sigma * rng.standard_normal(3)
        q[0, j] = qexp(np.r_[0.05 * rng.standard_normal(2), rng.uniform(-0.3, 0.3)])
        yaw_rate[j] = rng.uniform(-0.05, 0.05)
        pa[:, j] = np.einsum("ij,kjl->kil", La, rng.standard_normal((n, 3, 3)))  # [p v a] x axis
        pw[:, j] = np.einsum("ij,kjl->kil", Lw, rng.standard_normal((n, 2, 3)))
    for k in range(n - 1):
        ref = np.array([0.4 * np.sin(0.3 * k * dt), 0.0, 1.0])
        jerk = -(lam**3) * (p[k] - ref) - 3 * lam**2 * v[k] - 3 * lam * a[k]
        q_ref = qexp(np.c_[0 * yaw_rate, 0 * yaw_rate, yaw_rate * k * dt])
        alpha = -(lam_q**2) * qerr(q_ref, q[k]) - 2 * lam_q * w[k]
        p[k + 1] = p[k] + dt * v[k] + 0.5 * dt**2 * a[k] + jerk * dt**3 / 6 + pa[k, :, 0]
        v[k + 1] = v[k] + dt * a[k] + jerk * dt**2 / 2 + pa[k, :, 1]
        a[k + 1] = a[k] + jerk * dt + pa[k, :, 2]
        q[k + 1] = qmul(qmul(q[k], qexp(w[k] * dt + alpha * dt**2 / 2)), qexp(pw[k, :, 0]))
        w[k + 1] = w[k] + alpha * dt + pw[k, :, 1]
    t = np.arange(n) * dt
    return [
        _imu_and_start(
            rngs[j],
            t[1:],
            p[1:, j],
            q[1:, j],
            v[1:, j],
            w[1:, j],
            a[1:, j],
            s,
            p[0, j],
            q[0, j],
            v[0, j],
            w[0, j],
        )
        for j in range(S)
    ]


def model_flight(seed: int, duration: float, s: EskfSettings) -> Flight:
    return model_flights([seed], duration, s)[0]


def smooth_flight(seed: int, duration: float, s: EskfSettings) -> Flight:
    """A smooth analytic flight (sums of sines, roll/pitch/yaw), IMU from its derivatives."""
    rng = np.random.default_rng(seed)
    n = int(round(duration * IMU_RATE)) + 1
    t = np.arange(n) / IMU_RATE
    A = np.array([0.4, 0.3, 0.1]) * rng.uniform(0.5, 1.0, 3)
    om = rng.uniform(0.6, 1.2, 3)
    ph = rng.uniform(0, 2 * np.pi, 3)
    sa = om * t[:, None] + ph
    p = np.array([0.0, 0.0, 1.0]) + A * np.sin(sa)
    v = A * om * np.cos(sa)
    a = -A * om**2 * np.sin(sa)
    B = np.array([0.12, 0.12, 0.3]) * rng.uniform(0.5, 1.0, 3)
    nu = rng.uniform(0.8, 1.6, 3)
    ps = rng.uniform(0, 2 * np.pi, 3)
    e, ed = B * np.sin(nu * t[:, None] + ps), B * nu * np.cos(nu * t[:, None] + ps)
    r, pi, y = e.T
    rd, pd, yd = ed.T
    q = qmul(
        qmul(qexp(np.c_[0 * y, 0 * y, y]), qexp(np.c_[0 * y, pi, 0 * y])),
        qexp(np.c_[r, 0 * r, 0 * r]),
    )
    w = np.c_[
        rd - yd * np.sin(pi),
        pd * np.cos(r) + yd * np.sin(r) * np.cos(pi),
        -pd * np.sin(r) + yd * np.cos(r) * np.cos(pi),
    ]
    return _imu_and_start(rng, t[1:], p[1:], q[1:], v[1:], w[1:], a[1:], s, p[0], q[0], v[0], w[0])


def marker_measurements(
    rng: np.random.Generator,
    p: np.ndarray,
    q: np.ndarray,
    markers: np.ndarray,
    q_markers: np.ndarray | None = None,
    sigma_px: float = 1.0,
):
    """Visible marker poses in the body frame for F frames, with the corner-noise covariance.

    Returns (visible (F, M) bool, p_B (F, M, 3), q_B (F, M, 4), cov (F, M, 6, 6)), noise drawn.
    """
    F, M = p.shape[0], markers.shape[0]
    if q_markers is None:
        q_markers = np.tile(Q_ID, (M, 1))
    R_WB = rotm(q)
    p_B = np.einsum("fji,fmj->fmi", R_WB, markers[None] - p[:, None])
    q_B = qmul(qconj(q)[:, None], q_markers[None])
    R_CM = np.einsum("ji,fmjk->fmik", R_BC, rotm(q_B))
    p_C = np.einsum("ji,fmj->fmi", R_BC, p_B - P_BC)
    c = p_C[:, :, None] + np.einsum("fmij,kj->fmki", R_CM, TAG_CORNERS)  # (F, M, 4, 3)
    z = c[..., 2]
    zs = np.where(z > 0.1, z, 1.0)
    u = FOCAL * c[..., 0] / zs + CX
    vv = FOCAL * c[..., 1] / zs + CY
    vis = np.all((z > 0.1) & (u > 0) & (u < WIDTH) & (vv > 0) & (vv < HEIGHT), axis=-1)
    Jp = np.zeros(c.shape[:3] + (2, 3))
    Jp[..., 0, 0] = FOCAL / zs
    Jp[..., 1, 1] = FOCAL / zs
    Jp[..., 0, 2] = -FOCAL * c[..., 0] / zs**2
    Jp[..., 1, 2] = -FOCAL * c[..., 1] / zs**2
    # Corner k: c = p_C + R_CM Exp(dth) s_k, so dc/dth = -R_CM [s_k]x (local perturbation).
    Jr = -np.einsum("fmkij,fmjl,klo->fmkio", Jp, R_CM, skew(TAG_CORNERS))
    J = np.concatenate([Jp, Jr], -1).reshape(F, M, 8, 6)
    JtJ = np.einsum("fmki,fmkj->fmij", J, J) + np.where(vis, 0.0, 1.0)[..., None, None] * np.eye(6)
    cov_C = sigma_px**2 * np.linalg.inv(JtJ)
    T = np.zeros((6, 6))
    T[:3, :3] = R_BC
    T[3:, 3:] = np.eye(3)
    cov = np.einsum("ij,fmjk,lk->fmil", T, cov_C, T)
    cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))
    noise = np.einsum("fmij,fmj->fmi", np.linalg.cholesky(cov), rng.standard_normal((F, M, 6)))
    p_meas = p_B + noise[..., :3]
    q_meas = qmul(q_B, qexp(noise[..., 3:]))
    return vis, p_meas, q_meas, cov


# ------------------------------------------------------------------------------------ runner


@dataclass
class Record:
    t: np.ndarray
    nees_pose: np.ndarray  # body [p, theta], 6 dof
    nees_markers: list  # per checkpoint: NEES of every mapped marker
    pos_err: np.ndarray
    pos_sigma: np.ndarray  # sqrt(trace) of the position covariance
    n_visible: np.ndarray
    est: Estimator


def fly(
    flight: Flight,
    seed: int,
    settings: EskfSettings | dict | None = None,
    markers: np.ndarray = GROUND_MARKERS,
    dropout: tuple[float, float] | None = None,
    check_every: int = 6,
    max_markers: int = 16,
) -> Record:
    """Runs the Estimator on a flight; checkpoints right after every check_every-th frame."""
    rng = np.random.default_rng(10_000 + seed)
    est = Estimator(IMU_RATE, GYRO_NOISE, ACCEL_NOISE, settings=settings, max_markers=max_markers)
    est.reset(0.0, *flight.x0)
    frames = np.arange(CAM_EVERY - 1, len(flight.t), CAM_EVERY)
    vis, pm, qm, cov = marker_measurements(rng, flight.p[frames], flight.q[frames], markers)
    frame_of = {int(k): j for j, k in enumerate(frames)}
    ts, nees_p, nees_m, perr, psig, nvis = [], [], [], [], [], []
    for k, t in enumerate(flight.t):
        est.imu(t, flight.gyro[k], flight.accel[k])
        j = frame_of.get(k)
        if j is None:
            continue
        seen = np.flatnonzero(vis[j])
        if dropout is not None and dropout[0] <= t < dropout[1]:
            seen = seen[:0]
        obs = [
            MarkerObservation(int(i), t, pm[j, i], qm[j, i], cov[j, i], np.zeros((4, 2)))
            for i in seen
        ]
        est.markers(t, obs)
        if j % check_every:
            continue
        x = est.state()
        e = np.r_[flight.p[k] - x[:3], qerr(x[3:7], flight.q[k])]
        P = est.covariance_body()
        ts.append(t)
        nees_p.append(e @ np.linalg.solve(P[:6, :6], e))
        perr.append(np.linalg.norm(e[:3]))
        psig.append(np.sqrt(np.trace(P[:3, :3])))
        nvis.append(len(seen))
        ids, mp, mq, mc = (
            est.marker_ids(),
            est.marker_positions(),
            est.marker_quaternions(),
            est.marker_covariances(),
        )
        em = np.c_[markers[ids] - mp, qerr(mq, np.tile(Q_ID, (len(ids), 1)))]
        nees_m.append([e_ @ np.linalg.solve(c_, e_) for e_, c_ in zip(em, mc, strict=True)])
    return Record(
        np.array(ts), np.array(nees_p), nees_m, np.array(perr), np.array(psig), np.array(nvis), est
    )


def anees_band(dof: int, runs: int, p: float = 0.95) -> tuple[float, float]:
    """Two-sided band of the average NEES over ``runs`` independent runs (Bar-Shalom)."""
    return (
        chi2.ppf((1 - p) / 2, dof * runs) / runs,
        chi2.ppf((1 + p) / 2, dof * runs) / runs,
    )


# ------------------------------------------------------------------------------------ Jacobians


def body_plus(x: np.ndarray, d: np.ndarray) -> np.ndarray:
    """[p, q, v, w, a] (16) boxplus a 15-vector error."""
    return np.r_[x[:3] + d[:3], qmul(x[3:7], qexp(d[3:6])), x[7:16] + d[6:15]]


def body_minus(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    return np.r_[y[:3] - x[:3], qerr(x[3:7], y[3:7]), y[7:16] - x[7:16]]


def random_body(rng: np.random.Generator) -> np.ndarray:
    return np.r_[
        rng.normal(0, 1, 3),
        random_quat(rng),
        rng.normal(0, 1, 3),
        rng.normal(0, 2, 3),
        rng.normal(0, 2, 3),
    ]


def propagate(x: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    xn, F = _core.eskf_propagate(x[:3], x[3:7], x[7:10], x[10:13], x[13:16], dt)
    return np.asarray(xn), np.asarray(F)


@pytest.mark.parametrize("dt", [0.002, 0.05, 0.3])
def test_prediction_transition_matches_finite_differences(dt: float) -> None:
    rng = np.random.default_rng(1)
    h = 1e-6
    for _ in range(5):
        x = random_body(rng)
        xn, F = propagate(x, dt)
        Fd = np.zeros((15, 15))
        for j in range(15):
            d = np.zeros(15)
            d[j] = h
            yp, _ = propagate(body_plus(x, d), dt)
            ym, _ = propagate(body_plus(x, -d), dt)
            Fd[:, j] = (body_minus(yp, xn) - body_minus(ym, xn)) / (2 * h)
        np.testing.assert_allclose(F, Fd, atol=1e-7)
        # The nominal step itself: constant w and a.
        np.testing.assert_allclose(xn[:3], x[:3] + dt * x[7:10] + 0.5 * dt**2 * x[13:16])
        np.testing.assert_allclose(qerr(qmul(x[3:7], qexp(x[10:13] * dt)), xn[3:7]), 0, atol=1e-12)


def test_accelerometer_model_and_jacobian() -> None:
    rng = np.random.default_rng(2)
    h = 1e-6
    for _ in range(5):
        x = random_body(rng)
        f, H = (np.asarray(m) for m in _core.eskf_accel_model(x[3:7], x[13:16], G))
        np.testing.assert_allclose(f, rotm(x[3:7]).T @ (x[13:16] + [0, 0, G]), atol=1e-12)
        Hd = np.zeros((3, 15))
        for j in range(15):
            d = np.zeros(15)
            d[j] = h
            xp, xm = body_plus(x, d), body_plus(x, -d)
            fp = _core.eskf_accel_model(xp[3:7], xp[13:16], G)[0]
            fm = _core.eskf_accel_model(xm[3:7], xm[13:16], G)[0]
            Hd[:, j] = (np.asarray(fp) - np.asarray(fm)) / (2 * h)
        np.testing.assert_allclose(H, Hd, atol=1e-7)


def test_gyro_model_jacobian_is_selection_of_w() -> None:
    # The gyro observes w directly: one update must change only what correlates with w, and a
    # gyro update on a filter whose w is uncorrelated leaves p and the markers untouched.
    est = Estimator(IMU_RATE, GYRO_NOISE, ACCEL_NOISE)
    est.reset(0.0, np.zeros(3), Q_ID)
    x0, P0 = est.state(), est.covariance_body()
    assert est.core.update_gyro(0.0, np.array([0.01, -0.02, 0.005])) == EskfStatus.Accepted
    P1 = est.covariance_body()
    s_prior = P0[9, 9]
    k = s_prior / (s_prior + GYRO_NOISE**2)
    np.testing.assert_allclose(est.state()[10:13], k * np.array([0.01, -0.02, 0.005]), rtol=1e-12)
    np.testing.assert_allclose(np.diag(P1)[9:12], (1 - k) * s_prior, rtol=1e-12)
    np.testing.assert_allclose(est.state()[:10], x0[:10], atol=0)


def test_marker_model_and_jacobian() -> None:
    rng = np.random.default_rng(3)
    h = 1e-6

    def model(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        hp, hq, _ = _core.eskf_marker_model(z[0:3], z[3:7], z[7:10], z[10:14])
        return np.asarray(hp), np.asarray(hq)

    def plus(z: np.ndarray, d: np.ndarray) -> np.ndarray:
        return np.r_[
            z[0:3] + d[0:3],
            qmul(z[3:7], qexp(d[3:6])),
            z[7:10] + d[6:9],
            qmul(z[10:14], qexp(d[9:12])),
        ]

    for _ in range(5):
        z = np.r_[rng.normal(0, 1, 3), random_quat(rng), rng.normal(0, 1, 3), random_quat(rng)]
        hp, hq, H = (
            np.asarray(m) for m in _core.eskf_marker_model(z[0:3], z[3:7], z[7:10], z[10:14])
        )
        np.testing.assert_allclose(hp, rotm(z[3:7]).T @ (z[7:10] - z[0:3]), atol=1e-12)
        np.testing.assert_allclose(qerr(qmul(qconj(z[3:7]), z[10:14]), hq), 0, atol=1e-12)
        Hd = np.zeros((6, 12))
        for j in range(12):
            d = np.zeros(12)
            d[j] = h
            pp, qp = model(plus(z, d))
            pm, qm = model(plus(z, -d))
            Hd[:3, j] = (pp - pm) / (2 * h)
            # Rotation-vector residual Log(h(x_ref)^-1 h(x)), paper eq. 11.
            Hd[3:, j] = (qerr(hq, qp) - qerr(hq, qm)) / (2 * h)
        np.testing.assert_allclose(H, Hd, atol=1e-7)


# ------------------------------------------------------------------------------------ bookkeeping


def filter_with_markers(n: int, seed: int = 4) -> tuple[Estimator, np.random.Generator]:
    rng = np.random.default_rng(seed)
    est = Estimator(
        IMU_RATE, GYRO_NOISE, ACCEL_NOISE, settings={"marker_confirmations": 1}, max_markers=n + 2
    )
    est.reset(
        0.0,
        np.array([0.0, 0.0, 1.0]),
        random_quat(rng),
        rng.normal(0, 0.3, 3),
        rng.normal(0, 0.3, 3),
    )
    for k in range(1, 20):
        est.imu(k / IMU_RATE, rng.normal(0, 0.3, 3), np.array([0, 0, G]) + rng.normal(0, 0.3, 3))
    for i in range(n):
        A = rng.standard_normal((6, 6))
        cov = 1e-4 * (A @ A.T + np.eye(6))
        st = est.core.update_marker(est.time, i, rng.normal(0, 1, 3), random_quat(rng), cov)
        assert st == EskfStatus.Initialized
    return est, rng


def test_prediction_covariance_equals_dense_reference() -> None:
    est, _ = filter_with_markers(3)
    x = np.r_[est.state(), est.acceleration()]
    x16 = np.r_[x[:3], x[3:7], x[7:10], x[10:13], x[13:16]]
    P = est.covariance()
    dt = 0.004  # two sub-steps of max_dt = 0.002
    xh, F1 = propagate(x16, dt / 2)
    xn, F2 = propagate(xh, dt / 2)
    Q = np.asarray(est.core.process_noise(dt / 2))
    N = P.shape[0]
    Phi1, Phi2 = np.eye(N), np.eye(N)
    Phi1[:15, :15], Phi2[:15, :15] = F1, F2
    s = est.settings
    Qn = np.zeros((N, N))
    Qn[:15, :15] = Q
    # Markers are static but for their (small) process noise: diagonal only, no transition.
    qm = np.tile(
        np.repeat([s.marker_process_noise_position, s.marker_process_noise_rotation], 3), 3
    )
    Qn[15:, 15:] = np.diag(qm**2 * dt / 2)
    P_ref = Phi2 @ (Phi1 @ P @ Phi1.T + Qn) @ Phi2.T + Qn
    assert est.predict(est.time + dt) == EskfStatus.Accepted
    np.testing.assert_allclose(est.covariance(), P_ref, rtol=1e-10, atol=1e-15)
    np.testing.assert_allclose(est.state()[:3], xn[:3], atol=1e-12)
    off_diag = ~np.eye(N - 15, dtype=bool)
    np.testing.assert_array_equal(est.covariance()[15:, 15:][off_diag], P[15:, 15:][off_diag])


def test_augmentation_cross_covariances() -> None:
    est, rng = filter_with_markers(2)
    P = est.covariance()
    x = est.state()
    R = rotm(x[3:7])
    z_p, z_q = rng.normal(0, 1, 3), random_quat(rng)
    A = rng.standard_normal((6, 6))
    C = 1e-4 * (A @ A.T + np.eye(6))
    assert est.core.update_marker(est.time, 7, z_p, z_q, C) == EskfStatus.Initialized
    N = P.shape[0]
    Jx = np.zeros((6, N))
    Jx[:3, :3] = np.eye(3)
    Jx[:3, 3:6] = -R @ skew(z_p)
    Jx[3:, 3:6] = rotm(z_q).T
    Jn = np.zeros((6, 6))
    Jn[:3, :3] = -R
    Jn[3:, 3:] = -np.eye(3)
    P_new = est.covariance()
    np.testing.assert_allclose(P_new[:N, :N], P, atol=0)
    np.testing.assert_allclose(P_new[N:, :N], Jx @ P, rtol=1e-12, atol=1e-16)
    np.testing.assert_allclose(P_new[:N, N:], (Jx @ P).T, rtol=1e-12, atol=1e-16)
    np.testing.assert_allclose(P_new[N:, N:], Jx @ P @ Jx.T + Jn @ C @ Jn.T, rtol=1e-10, atol=1e-16)
    np.testing.assert_allclose(est.marker_positions()[2], x[:3] + R @ z_p, atol=1e-12)
    np.testing.assert_allclose(qerr(est.marker_quaternions()[2], qmul(x[3:7], z_q)), 0, atol=1e-12)
    assert est.marker_ids().tolist() == [0, 1, 7]


def check_marker_update_against_dense_reference(
    est: Estimator, rng: np.random.Generator, slot: int = 1
) -> np.ndarray:
    """One marker update of ``est`` against a dense numpy ESKF update (K, Joseph form, injection,
    reset P <- M P M^T of the right-invariant coordinates), built from eskf_marker_model.
    Returns the error-state correction dx of the reference."""
    P = est.covariance()
    x = est.state()
    n = len(est.marker_ids())
    o = 15 + 6 * slot
    mp, mq = est.marker_positions()[slot], est.marker_quaternions()[slot]
    hp, hq, Hs = (np.asarray(m) for m in _core.eskf_marker_model(x[:3], x[3:7], mp, mq))
    z_p = hp + rng.normal(0, 0.01, 3)
    z_q = qmul(hq, qexp(rng.normal(0, 0.01, 3)))
    C = np.diag([1e-4, 2e-4, 3e-4, 1e-4, 1e-4, 2e-4])
    N = P.shape[0]
    H = np.zeros((6, N))
    H[:, 0:6], H[:, o : o + 6] = Hs[:, 0:6], Hs[:, 6:12]
    r = np.r_[z_p - hp, qerr(hq, z_q)]
    S = H @ P @ H.T + C
    K = P @ H.T @ np.linalg.inv(S)
    dx = K @ r
    IKH = np.eye(N) - K @ H
    P_post = IKH @ P @ IKH.T + K @ C @ K.T  # Joseph form
    # Reset to the new estimate, M = T(x_new)^-1 T(x_old) (see eskf.hpp): world vectors couple to
    # the body rotation error through the rotation BEFORE the update, rotation blocks turn by
    # Exp(-dtheta).
    R_old = rotm(x[3:7])
    Mr = np.eye(N)
    for off in [0, 6, 12] + [15 + 6 * i for i in range(n)]:
        Mr[off : off + 3, 3:6] = -skew(dx[off : off + 3]) @ R_old
    for off in [3] + [15 + 6 * i + 3 for i in range(n)]:
        Mr[off : off + 3, off : off + 3] = rotm(qexp(-dx[off : off + 3]))
    P_ref = Mr @ P_post @ Mr.T
    assert (
        est.core.update_marker(est.time, int(est.marker_ids()[slot]), z_p, z_q, C)
        == EskfStatus.Accepted
    )
    assert est.stats.last_nis_marker == pytest.approx(r @ np.linalg.solve(S, r), rel=1e-9)
    np.testing.assert_allclose(est.covariance(), P_ref, rtol=1e-8, atol=1e-12 * np.abs(P).max())
    x1 = est.state()
    np.testing.assert_allclose(x1[:3], x[:3] + dx[:3], atol=1e-12)
    np.testing.assert_allclose(qerr(qmul(x[3:7], qexp(dx[3:6])), x1[3:7]), 0, atol=1e-12)
    np.testing.assert_allclose(est.marker_positions()[slot], mp + dx[o : o + 3], atol=1e-12)
    assert abs(np.linalg.norm(x1[3:7]) - 1) < 1e-14
    return dx


def test_marker_update_equals_dense_reference() -> None:
    """Markers mapped just before the update: the update corrects mostly the marker."""
    est, rng = filter_with_markers(3)
    check_marker_update_against_dense_reference(est, rng)


def test_marker_update_after_propagation_equals_dense_reference() -> None:
    """1 s of IMU propagation between mapping and update: the body has drifted from the map, the
    update corrects the body attitude by about 1e-3 rad and so exercises the reset's coupling of
    the world vectors to the body rotation error (-[d_k]x R_old, R_old the rotation before the
    update: with the rotation after it the covariance is off by far more than 1e-8)."""
    est, rng = filter_with_markers(3)
    gyro, accel = rng.normal(0, 0.3, 3), np.array([0, 0, G]) + rng.normal(0, 0.3, 3)
    t0 = est.time
    for k in range(1, int(IMU_RATE) + 1):
        est.imu(t0 + k / IMU_RATE, gyro, accel)
    assert est.time == pytest.approx(t0 + 1.0)
    dx = check_marker_update_against_dense_reference(est, rng)
    assert np.linalg.norm(dx[3:6]) > 2e-4  # the body attitude is really corrected


def test_reset_sets_initial_covariance_and_clears_map() -> None:
    est, _ = filter_with_markers(2)
    s = est.settings
    est.reset(1.0, [1, 2, 3], [0, 0, 0, 2.0], velocity=[0.1, 0, 0])
    assert len(est.marker_ids()) == 0 and est.time == 1.0
    sig = np.repeat(
        [
            s.initial_position_sigma,
            s.initial_attitude_sigma,
            s.initial_velocity_sigma,
            s.initial_angular_velocity_sigma,
            s.initial_acceleration_sigma,
        ],
        3,
    )
    np.testing.assert_allclose(est.covariance_body(), np.diag(sig**2))
    np.testing.assert_allclose(est.state(), [1, 2, 3, 0, 0, 0, 1, 0.1, 0, 0, 0, 0, 0])


# ------------------------------------------------------------------------------------ flights


SEEDS = range(20)


@pytest.fixture(scope="module")
def model_records() -> list[Record]:
    s = make_settings()
    return [fly(f, seed) for seed, f in zip(SEEDS, model_flights(SEEDS, 6.0, s), strict=True)]


def test_consistency_body_and_marker_nees(model_records: list[Record]) -> None:
    """Average NEES over 20 seeds inside the two-sided 95 % band of the 20-run average, for the
    body pose and for the marker poses; checkpoints every 0.1 s are averaged within a run (the band
    of 20 runs is the honest one: checkpoints of one run are correlated)."""
    lo, hi = anees_band(6, len(model_records))
    body = np.mean([r.nees_pose.mean() for r in model_records])
    markers = np.mean([np.mean(np.concatenate(r.nees_markers)) for r in model_records])
    assert lo < body < hi, (lo, body, hi)
    assert lo < markers < hi, (lo, markers, hi)
    # Over time too: no checkpoint's 20-run average NEES far outside the band (no divergence).
    per_time = np.mean([r.nees_pose for r in model_records], axis=0)
    assert np.mean((per_time > lo) & (per_time < hi)) > 0.8
    assert np.all(per_time < 2 * hi)


def test_position_rmse_with_two_markers(model_records: list[Record]) -> None:
    err = np.concatenate([r.pos_err[r.n_visible >= 2] for r in model_records])
    assert err.size > 0.8 * sum(r.pos_err.size for r in model_records)
    rmse = np.sqrt(np.mean(err**2))
    assert rmse < 0.05, rmse
    for r in model_records:
        st = r.est.stats
        assert st.nonfinite == st.invalid == st.stale == 0
        assert st.markers_ignored == 0
        # 99 % gates: few rejections of good data.
        assert st.marker_rejected <= 0.03 * st.marker_accepted
        assert st.gyro_rejected <= 0.03 * st.gyro_accepted
        assert st.accel_rejected <= 0.03 * st.accel_accepted


def test_smooth_flight_accuracy_and_not_overconfident() -> None:
    """A smooth analytic flight (a truth the random-walk model does not describe exactly): the
    defaults stay accurate and do not become overconfident."""
    s = make_settings()
    recs = [fly(smooth_flight(seed, 6.0, s), seed) for seed in range(6)]
    _, hi = anees_band(6, len(recs))
    body = np.mean([r.nees_pose.mean() for r in recs])
    markers = np.mean([np.mean(np.concatenate(r.nees_markers)) for r in recs])
    assert body < hi and markers < hi, (body, markers, hi)
    err = np.concatenate([r.pos_err[r.n_visible >= 2] for r in recs])
    assert np.sqrt(np.mean(err**2)) < 0.05


def test_dropout_drifts_like_imu_integration_and_recovers() -> None:
    """No markers from 3 s to 6 s: the position covariance grows, the error grows, consistently
    with that covariance (IMU integration); when the markers come back the error collapses."""
    s = make_settings()
    seeds = range(10)
    recs = [
        fly(f, seed, dropout=(3.0, 6.0), check_every=3)
        for seed, f in zip(seeds, model_flights(seeds, 7.5, s), strict=True)
    ]
    t = recs[0].t
    before = (t > 2.5) & (t < 3.0)
    gap = (t >= 3.0) & (t < 6.0)
    end_gap = (t > 5.7) & (t < 6.0)
    after = t > 6.3
    for r in recs:
        sig = r.pos_sigma[gap]
        assert np.all(np.diff(sig) > 0), "position covariance must grow without markers"
        assert sig[-1] > 4 * r.pos_sigma[before].mean()
        assert r.pos_sigma[after].mean() < 1.5 * r.pos_sigma[before].mean()
    rms = lambda sel: np.sqrt(np.mean(np.concatenate([r.pos_err[sel] for r in recs]) ** 2))  # noqa: E731
    err_before, err_end, err_after = rms(before), rms(end_gap), rms(after)
    assert err_end > 3 * err_before, (err_before, err_end)
    assert err_after < 0.05 and err_after < 0.4 * err_end, (err_after, err_end)
    # The drift is what the covariance predicts: NEES during the gap and after it in the band.
    lo, hi = anees_band(6, len(recs))
    for sel in (gap, after):
        nees = np.mean([r.nees_pose[sel].mean() for r in recs])
        assert lo < nees < hi, (lo, nees, hi)


# ------------------------------------------------------------------------------------ hygiene


def steady_filter(seed: int = 5, duration: float = 1.5) -> tuple[Estimator, Flight, tuple]:
    """A filter on a flight over the markers; ``feed`` runs it."""
    s = make_settings()
    fl = model_flight(seed, duration, s)
    rng = np.random.default_rng(seed)
    est = Estimator(IMU_RATE, GYRO_NOISE, ACCEL_NOISE)
    est.reset(0.0, *fl.x0)
    frames = np.arange(CAM_EVERY - 1, len(fl.t), CAM_EVERY)
    meas = marker_measurements(rng, fl.p[frames], fl.q[frames], GROUND_MARKERS)
    return est, fl, (frames, meas)


def feed(est: Estimator, fl: Flight, frames_meas: tuple, k0: int, k1: int) -> None:
    frames, (vis, pm, qm, cov) = frames_meas
    frame_of = {int(k): j for j, k in enumerate(frames)}
    for k in range(k0, k1):
        est.imu(fl.t[k], fl.gyro[k], fl.accel[k])
        j = frame_of.get(k)
        if j is not None:
            obs = [
                MarkerObservation(int(i), fl.t[k], pm[j, i], qm[j, i], cov[j, i], np.zeros((4, 2)))
                for i in np.flatnonzero(vis[j])
            ]
            est.markers(fl.t[k], obs)


def test_false_detection_and_imu_spike_are_gated_and_counted() -> None:
    est, fl, fm = steady_filter()
    feed(est, fl, fm, 0, 500)
    frames, (vis, pm, qm, cov) = fm
    j = int(np.searchsorted(frames, 500))
    k = int(frames[j])
    feed(est, fl, fm, 500, k)
    i = int(np.flatnonzero(vis[j])[0])
    est.predict(fl.t[k])
    st0 = est.stats
    x_before = est.state()
    # Wrong pose for a known id: 0.3 m off, then 20 deg off.
    wrong_p = MarkerObservation(
        i, fl.t[k], pm[j, i] + [0.3, 0, 0], qm[j, i], cov[j, i], np.zeros((4, 2))
    )
    wrong_q = MarkerObservation(
        i,
        fl.t[k],
        pm[j, i],
        qmul(qm[j, i], qexp(np.array([0, 0.35, 0]))),
        cov[j, i],
        np.zeros((4, 2)),
    )
    assert est.markers(fl.t[k], [wrong_p, wrong_q]) == [EskfStatus.RejectedGate] * 2
    assert est.stats.marker_rejected == st0.marker_rejected + 2
    np.testing.assert_array_equal(est.state()[:7], x_before[:7])
    # IMU spikes: gyro +1 rad/s, accelerometer +3 m/s^2 on one sample.
    kk = k + 1
    g, a = est.imu(fl.t[kk], fl.gyro[kk] + [1.0, 0, 0], fl.accel[kk] + [0, 3.0, 0])
    assert (g, a) == (EskfStatus.RejectedGate, EskfStatus.RejectedGate)
    assert est.stats.gyro_rejected == st0.gyro_rejected + 1
    assert est.stats.accel_rejected == st0.accel_rejected + 1
    # The filter carries on normally.
    feed(est, fl, fm, kk + 1, len(fl.t))
    x = est.state()
    assert np.linalg.norm(x[:3] - fl.p[-1]) < 0.03
    assert est.stats.marker_rejected <= st0.marker_rejected + 2 + 3


def test_nonfinite_and_invalid_inputs_are_rejected_and_counted() -> None:
    est, fl, fm = steady_filter()
    feed(est, fl, fm, 0, 100)
    t = fl.t[100]
    x0, P0 = est.state(), est.covariance()
    nan3 = np.array([np.nan, 0, 0])
    assert est.imu(t, nan3, fl.accel[100]) == (EskfStatus.RejectedNonFinite, EskfStatus.Accepted)
    assert est.core.update_accel(t, np.array([0, np.inf, 0])) == EskfStatus.RejectedNonFinite
    assert est.predict(float("nan")) == EskfStatus.RejectedNonFinite
    cov = np.eye(6) * 1e-4
    bad = [
        MarkerObservation(0, t, nan3, Q_ID, cov, np.zeros((4, 2))),
        MarkerObservation(0, t, np.zeros(3), Q_ID, cov * np.nan, np.zeros((4, 2))),
    ]
    assert est.markers(t, bad) == [EskfStatus.RejectedNonFinite] * 2
    assert est.stats.nonfinite == 5
    not_pd = -np.eye(6)
    zero_q = np.zeros(4)
    invalid = [
        MarkerObservation(0, t, np.zeros(3), Q_ID, not_pd, np.zeros((4, 2))),
        MarkerObservation(0, t, np.zeros(3), zero_q, cov, np.zeros((4, 2))),
    ]
    assert est.markers(t, invalid) == [EskfStatus.RejectedInvalid] * 2
    assert est.stats.invalid == 2
    assert np.all(np.isfinite(est.state())) and np.all(np.isfinite(est.covariance()))
    # Only the accepted accelerometer sample changed the state.
    assert np.linalg.norm(est.state()[:3] - x0[:3]) < 1e-3
    assert est.covariance().shape == P0.shape


def test_stale_samples_are_dropped_and_counted() -> None:
    est, fl, fm = steady_filter()
    feed(est, fl, fm, 0, 100)
    t = est.time
    x0, P0 = est.state(), est.covariance()
    assert est.imu(t - 0.01, fl.gyro[90], fl.accel[90]) == (EskfStatus.Stale, EskfStatus.Stale)
    obs = [MarkerObservation(0, t - 0.02, np.zeros(3), Q_ID, np.eye(6) * 1e-4, np.zeros((4, 2)))]
    assert est.markers(t - 0.02, obs) == [EskfStatus.Stale]
    assert est.predict(t - 1.0) == EskfStatus.Stale
    assert est.stats.stale == 4
    np.testing.assert_array_equal(est.state(), x0)
    np.testing.assert_array_equal(est.covariance(), P0)
    # Same timestamp is not stale (gyro and accelerometer of one sample, several markers).
    assert est.predict(t) == EskfStatus.Accepted


def test_marker_weight_falls_after_leaving_view_and_stays_high_while_seen() -> None:
    est, fl, fm = steady_filter(duration=3.5)
    frames, (vis, pm, qm, cov) = fm
    k_leave = 500
    # Marker `gone` is seen until 1 s, then hidden; the others stay.
    gone = int(np.flatnonzero(vis[np.searchsorted(frames, 400)])[0])
    vis = vis.copy()
    vis[frames >= k_leave, gone] = False
    fm2 = (frames, (vis, pm, qm, cov))
    weights_seen = []
    frame_of = {int(k): j for j, k in enumerate(frames)}
    below = None
    for k in range(len(fl.t)):
        feed(est, fl, fm2, k, k + 1)
        ids = est.marker_ids().tolist()
        if gone not in ids:
            continue
        w = est.marker_weights(1.0)[ids.index(gone)]
        if 100 <= k < k_leave:
            weights_seen.append(w)
            if k in frame_of:
                seen_w = est.marker_weights(1.0)[vis[frame_of[k]][ids]]
                assert np.all(seen_w > 0.9)
        if k >= k_leave and below is None and w < 0.1:
            below = fl.t[k] - fl.t[k_leave - 1]
    assert min(weights_seen) > 0.9, min(weights_seen)
    assert below is not None and below < 2.0, below
    # The aging lives in the weights, not in the filter: the marker block is untouched by it.
    slot = est.marker_ids().tolist().index(gone)
    assert np.trace(est.marker_covariances()[slot]) < 0.01
    assert est.marker_traces()[slot] > 2.3


def test_markers_beyond_capacity_are_ignored_and_counted() -> None:
    est = Estimator(
        IMU_RATE, GYRO_NOISE, ACCEL_NOISE, settings={"marker_confirmations": 1}, max_markers=2
    )
    est.reset(0.0, [0, 0, 1], Q_ID)
    cov = np.eye(6) * 1e-4
    obs = [
        MarkerObservation(i, 0.0, np.array([0.1 * i, 0, -1]), Q_ID, cov, np.zeros((4, 2)))
        for i in (5, 6, 7, 8)
    ]
    st = est.markers(0.0, obs)
    assert st == [EskfStatus.Initialized] * 2 + [EskfStatus.IgnoredCapacity] * 2
    assert est.stats.markers_ignored == 2 and est.stats.markers_initialized == 2
    assert est.marker_ids().tolist() == [5, 6]
    assert est.covariance().shape == (27, 27)
    # Known ones are still fused; the ignored ones stay ignored.
    st = est.markers(0.0, [obs[0], obs[3]])
    assert st == [EskfStatus.Accepted, EskfStatus.IgnoredCapacity]


def test_new_ids_are_mapped_only_when_confirmed() -> None:
    """Default: a new id needs 2 sightings at distinct times within 0.1 s, so a one-frame ghost
    (a wrong id from the detector) never takes a slot."""
    est = Estimator(IMU_RATE, GYRO_NOISE, ACCEL_NOISE, max_markers=4)
    est.reset(0.0, [0, 0, 1], Q_ID)
    cov = np.eye(6) * 1e-4

    def ob(i: int, t: float) -> MarkerObservation:
        return MarkerObservation(i, t, np.array([0.1 * i, 0, -1]), Q_ID, cov, np.zeros((4, 2)))

    assert est.markers(0.0, [ob(1, 0.0), ob(2, 0.0)]) == [EskfStatus.Pending] * 2
    assert est.markers(0.0, [ob(1, 0.0)]) == [EskfStatus.Pending]  # same frame: no count
    assert est.markers(0.02, [ob(1, 0.02)]) == [EskfStatus.Initialized]
    assert est.markers(0.04, [ob(1, 0.04)]) == [EskfStatus.Accepted]
    # Id 2 comes back after the window: starts over.
    assert est.markers(0.2, [ob(2, 0.2)]) == [EskfStatus.Pending]
    assert est.markers(0.21, [ob(2, 0.21)]) == [EskfStatus.Initialized]
    # Many one-frame ghosts (more than the candidate buffer) leave the map alone.
    for k, i in enumerate(range(100, 130)):
        t = 0.3 + 0.02 * k
        assert est.markers(t, [ob(i, t)]) == [EskfStatus.Pending]
    assert est.marker_ids().tolist() == [1, 2]
    assert est.stats.markers_unconfirmed == 2 + 1 + 1 + 30
    assert est.stats.markers_initialized == 2


# ------------------------------------------------------------------------------------ API


def test_state_layout_has_world_velocity() -> None:
    est = Estimator(IMU_RATE, GYRO_NOISE, ACCEL_NOISE)
    q = qexp(np.array([0.0, 0.0, np.pi / 2]))  # yawed 90 deg: body x = world y
    est.reset(0.0, [0, 0, 1], q, velocity=[1.0, 0, 0], angular_velocity=[0, 0, 0.1])
    x = est.state()
    assert x.shape == (13,)
    np.testing.assert_allclose(x[7:10], [1.0, 0, 0])  # world frame, as given
    np.testing.assert_allclose(x[10:13], [0, 0, 0.1])
    # Integrate 0.1 s of the IMU of a constant world velocity: the position moves along world x.
    for k in range(1, 51):
        f_body = rotm(qmul(q, qexp(np.array([0, 0, 0.1 * k / IMU_RATE])))).T @ [0, 0, G]
        est.imu(k / IMU_RATE, [0, 0, 0.1], f_body)
    x = est.state()
    np.testing.assert_allclose(x[:3], [0.1, 0, 1], atol=2e-3)
    np.testing.assert_allclose(x[7:10], [1, 0, 0], atol=0.02)


def test_api_errors_and_from_platform() -> None:
    with pytest.raises(ConfigError, match="imu.rate"):
        Estimator(0.0, GYRO_NOISE, ACCEL_NOISE)
    with pytest.raises(ConfigError, match="estimator_settings.gate_marker"):
        Estimator(IMU_RATE, GYRO_NOISE, ACCEL_NOISE, settings={"gate_marker": -1.0})
    with pytest.raises(ConfigError, match="unknown field"):
        Estimator(IMU_RATE, GYRO_NOISE, ACCEL_NOISE, settings={"gate_markers": 1.0})
    est = Estimator(IMU_RATE, GYRO_NOISE, ACCEL_NOISE)
    with pytest.raises(ValueError, match="reset"):
        est.imu(0.0, np.zeros(3), np.zeros(3))
    est.reset(0.0, [0, 0, 1], Q_ID)
    obs = MarkerObservation(0, 0.5, np.zeros(3), Q_ID, np.eye(6), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="frame t"):
        est.markers(0.4, [obs])
    with pytest.raises(ValueError):
        est.reset(0.0, [0, 0], Q_ID)
    # Run-time settings: a mapping of overrides, validated.
    est.settings = {"marker_aging_noise": 1.0}
    assert est.settings.marker_aging_noise == 1.0
    with pytest.raises(ConfigError):
        est.settings = {"max_dt": 0.0}
    with pytest.raises(ConfigError, match="integer"):
        est.settings = {"marker_confirmations": 1.5}
    est.settings = {"marker_confirmations": 3.0}
    assert est.settings.marker_confirmations == 3

    class Imu:
        rate, gyro_noise, accel_noise = 200.0, 0.05, 0.3

    class Platform:
        imu = Imu()

    est = Estimator.from_platform(Platform(), max_markers=4)
    s = est.settings
    assert (s.gyro_noise, s.accel_noise, s.max_dt, est.capacity) == (0.05, 0.3, 1 / 200.0, 4)


def test_from_platform_config_and_file(quadrotor) -> None:
    est = Estimator.from_platform(quadrotor)
    s = est.settings
    assert (s.gyro_noise, s.accel_noise) == (quadrotor.imu.gyro_noise, quadrotor.imu.accel_noise)
    assert s.max_dt == pytest.approx(1.0 / quadrotor.imu.rate)
    assert est.capacity == 16
    from conftest import MODELS

    est2 = Estimator.from_platform(MODELS / "quadrotor.yaml", max_markers=3)
    assert est2.capacity == 3 and est2.settings.gyro_noise == s.gyro_noise
    # An ideal IMU (noise 0) is accepted with a small floor.
    assert Estimator(IMU_RATE, 0.0, 0.0).settings.gyro_noise > 0


def test_benchmark_reports_the_bench_keys() -> None:
    out = benchmark(markers=(4, 10), repetitions=50)
    assert set(out) >= {"eskf_predict_m10", "eskf_marker_update_m10", "eskf_scaling"}
    assert set(out["eskf_predict_m10"]) >= {"median", "p99", "min"}
    assert out["eskf_scaling"]["markers"] == [4, 10]
    assert all(v > 0 for v in out["eskf_scaling"]["predict_median_us"])
    assert out["eskf_marker_update_m10"]["min"] > out["eskf_predict_m10"]["min"]
    assert isinstance(EskfSettings(), EskfSettings)


def test_imu_gate_lockout_recovers_after_consecutive_rejections() -> None:
    """A single spike is rejected; a sustained change the model did not expect (a step of 4 m/s^2
    in the specific force, an aggressive manoeuvre) is accepted after ``imu_lockout_samples``
    consecutive rejections instead of locking the accelerometer out for good."""
    est, fl, fm = steady_filter()
    feed(est, fl, fm, 0, 400)
    n = est.settings.imu_lockout_samples
    st0 = est.stats
    step = np.array([0.0, 4.0, 0.0])
    statuses = [
        est.imu(fl.t[k], fl.gyro[k], fl.accel[k] + step)[1] for k in range(400, 400 + 3 * n)
    ]
    assert statuses[: n - 1] == [EskfStatus.RejectedGate] * (n - 1)
    assert statuses[n - 1] == EskfStatus.Accepted
    assert all(s == EskfStatus.Accepted for s in statuses[n:])
    assert est.stats.accel_recoveries == st0.accel_recoveries + 1
    # The filter follows the new specific force within a few samples.
    a_meas = fl.accel[400 + 3 * n - 1] + step
    R = rotation_from_wxyz(est.state()[3:7])
    f_est = R.T @ (est.acceleration() + [0.0, 0.0, 9.81])
    assert np.linalg.norm(f_est - a_meas) < 0.5


def rotation_from_wxyz(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


# ------------------------------------------------------------------ deferred marker blocks

# 12 ground markers under the flight.
DEFER_MARKERS = np.array(
    [[x, y, 0.0] for x in (-0.7, -0.35, 0.0, 0.35, 0.7) for y in (-0.3, 0.3)]
    + [[-0.2, 0.0, 0.0], [0.2, 0.0, 0.0]]
)


def deferred_twins(
    settings: list[dict], seed: int = 3, duration: float = 1.2, getters=None
) -> tuple[list[Estimator], float]:
    """Filters with the given settings on the same flight, IMU spikes and a lock-out; after every
    frame ``getters(filters)`` if given, else the largest difference of the last one's covariance
    from the first's, relative to sqrt(P_ii P_jj) (returned with the filters)."""
    rng = np.random.default_rng(seed)
    fl = smooth_flight(seed, duration, EskfSettings())
    frames = np.arange(CAM_EVERY - 1, len(fl.t), CAM_EVERY)
    vis, pm, qm, cov = marker_measurements(rng, fl.p[frames], fl.q[frames], DEFER_MARKERS)
    accel = fl.accel.copy()
    accel[rng.choice(len(fl.t), 4, replace=False)] += rng.normal(0.0, 5.0, (4, 3))
    k0 = len(fl.t) // 2
    accel[k0 : k0 + 7] += [3.0, -2.0, 1.0]  # a lock-out and its recovery
    ests = [
        Estimator(IMU_RATE, GYRO_NOISE, ACCEL_NOISE, settings=s, max_markers=12) for s in settings
    ]
    for e in ests:
        e.reset(0.0, *fl.x0)
    frame_of = {int(k): j for j, k in enumerate(frames)}
    worst = 0.0
    for k, t in enumerate(fl.t):
        st = [e.imu(t, fl.gyro[k], accel[k]) for e in ests]
        assert all(s == st[0] for s in st)
        if getters is not None and k % 3 == 1:
            getters(ests)
        j = frame_of.get(k)
        if j is None:
            continue
        obs = [
            MarkerObservation(int(i), t, pm[j, i], qm[j, i], cov[j, i], np.zeros((4, 2)))
            for i in np.flatnonzero(vis[j])
            if rng.random() > 0.1
        ]
        st = [e.markers(t, obs) for e in ests]
        assert all(s == st[0] for s in st)
        if getters is None:
            P0, P1 = ests[0].covariance(), ests[-1].covariance()
            sd = np.sqrt(np.diag(P0))
            worst = max(worst, float(np.max(np.abs(P1 - P0) / np.outer(sd, sd))))
    assert ests[-1].stats.accel_recoveries == ests[0].stats.accel_recoveries >= 1
    return ests, worst


def assert_same_filter(a: Estimator, b: Estimator, tol: float) -> None:
    np.testing.assert_array_equal(a.marker_ids(), b.marker_ids())
    np.testing.assert_allclose(b.state(), a.state(), rtol=0, atol=tol)
    np.testing.assert_allclose(b.marker_positions(), a.marker_positions(), rtol=0, atol=tol)
    np.testing.assert_allclose(b.marker_quaternions(), a.marker_quaternions(), rtol=0, atol=tol)


def test_deferred_marker_blocks_equal_the_direct_filter() -> None:
    """defer_marker_blocks against the direct path on a flight over 12 markers (the whole
    covariance at every frame). The deferred path leaves out terms second order in the IMU
    updates' marker corrections d (C A_tt C^T, ... in eskf.cpp, Eskf::flush); those of one
    deferral are ~1e-12 of sqrt(P_ii P_jj) at |d| ~ 1e-6, but a marker update whose innovation
    covariance is much smaller than the marker's block (a freshly mapped marker) amplifies them
    about 100x. With the default defer_max_correction (1e-6) the largest measured difference is
    4e-10 (1e-8 asserted); deferring every update (no direct fallback) 5e-8 (1e-6 asserted)."""
    direct = {"defer_marker_blocks": False}
    ests, worst = deferred_twins([direct, {"defer_marker_blocks": True}])
    assert worst < 1e-8
    assert_same_filter(ests[0], ests[1], 1e-10)
    st = ests[1].stats
    assert st.imu_updates_deferred > 10 * st.imu_updates_direct > 0
    assert ests[0].stats.imu_updates_deferred == ests[0].stats.imu_updates_direct == 0
    ests, worst = deferred_twins([direct, {"defer_max_correction": 1e300}])
    assert worst < 1e-6
    assert_same_filter(ests[0], ests[1], 1e-8)
    assert ests[1].stats.imu_updates_direct == 0


def test_deferred_marker_blocks_read_through_every_getter() -> None:
    """Every reader of the marker blocks between IMU samples sees the deferred terms: the getters
    that build a block on the fly (marker covariances and traces, predictions, snapshot) agree
    with the full covariance (which applies the terms) and with the direct filter; reading does
    not change what follows (a deferred twin that is never read ends the same)."""
    direct = {"defer_marker_blocks": False}
    deferred = {"defer_max_correction": 1e300}  # every IMU update deferred

    def read(ests: list[Estimator]) -> None:
        a, b = ests[0], ests[1]  # direct, deferred and read
        Pb0, Pb = a.covariance_body(), b.covariance_body()
        sd = np.sqrt(np.diag(Pb0))
        assert np.max(np.abs(Pb - Pb0) / np.outer(sd, sd)) < 1e-6
        C, tr, snap = b.marker_covariances(), b.marker_traces(), b.snapshot().marker_traces
        pred = b.predicted_markers()
        single = {i: b.core.predict_marker(i)[2] for i in pred}
        P = b.covariance()  # applies the deferred terms
        n = len(tr)
        np.testing.assert_array_equal(snap, tr)
        blocks = P[15:, 15:].reshape(n, 6, n, 6)[np.arange(n), :, np.arange(n), :]
        np.testing.assert_allclose(C, blocks, rtol=0, atol=1e-12 * np.abs(P).max())
        np.testing.assert_allclose(b.marker_covariances(), blocks, rtol=0, atol=0)
        np.testing.assert_allclose(b.marker_traces(), tr, rtol=1e-12)
        after = b.predicted_markers()
        for i in pred:
            np.testing.assert_array_equal(single[i], pred[i][2])
            np.testing.assert_allclose(
                after[i][2], pred[i][2], rtol=0, atol=1e-12 * np.abs(P).max()
            )
        # Against the direct filter (the tolerance of the test above, without the fallback).
        P0 = a.covariance()
        sd = np.sqrt(np.diag(P0))
        assert np.max(np.abs(P - P0) / np.outer(sd, sd)) < 1e-6
        np.testing.assert_allclose(tr, a.marker_traces(), rtol=1e-7)

    ests, _ = deferred_twins([direct, deferred, deferred], getters=read)
    a, b, c = ests
    assert_same_filter(a, b, 1e-8)
    # Reading moves only the flushes, hence the left-out second-order terms: as against direct.
    assert_same_filter(b, c, 1e-8)
    P, Pc = b.covariance(), c.covariance()
    sd = np.sqrt(np.diag(P))
    assert np.max(np.abs(Pc - P) / np.outer(sd, sd)) < 1e-6
