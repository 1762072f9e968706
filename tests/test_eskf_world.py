"""ESKF on the MuJoCo world: physics at 1 kHz with motor lag, the world's noisy IMU at 500 Hz, a
geometric camera at 60 Hz (poses drawn from the 1 px corner covariance, as in test_eskf.py), and a
simple geometric controller on the true state that flies a small figure over the markers."""

from __future__ import annotations

import numpy as np

from pcnmpc.estimation.eskf import Estimator
from pcnmpc.sim.markers import MarkerSpec
from pcnmpc.sim.world import World
from pcnmpc.vision import GeometricCamera
from pcnmpc.vision.observation import MarkerObservation
from test_eskf import (
    GROUND_MARKERS,
    Q_ID,
    anees_band,
    marker_measurements,
    qerr,
    qexp,
    qmul,
    rotm,
)


def reference(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    A, w = np.array([0.3, 0.2, 0.1]), np.array([0.8, 1.1, 0.7])
    s, c = np.sin(w * t), np.cos(w * t)
    return np.array([0, 0, 1.0]) + A * s, A * w * c, -A * w**2 * s


def control(plat, model, x: np.ndarray, t: float) -> np.ndarray:
    """Thrusts of a geometric controller (position PD -> thrust direction -> attitude PD)."""
    p, q, v, w = x[0:3], x[3:7], x[7:10], x[10:13]
    p_r, v_r, a_r = reference(t)
    a_des = a_r + 6.0 * (p_r - p) + 4.0 * (v_r - v) + np.array([0, 0, 9.81])
    R = rotm(q)
    z_d = a_des / np.linalg.norm(a_des)
    x_c = np.array([1.0, 0, 0])
    y_d = np.cross(z_d, x_c)
    y_d /= np.linalg.norm(y_d)
    R_d = np.c_[np.cross(y_d, z_d), y_d, z_d]
    E = 0.5 * (R_d.T @ R - R.T @ R_d)
    e_R = np.array([E[2, 1], E[0, 2], E[1, 0]])
    J = plat.inertia if np.ndim(plat.inertia) == 2 else np.diag(plat.inertia)
    moment = J @ (-60.0 * e_R - 12.0 * w) + np.cross(w, J @ w)
    force = plat.mass * a_des @ R[:, 2]
    G = np.vstack([np.asarray(model.Gf), np.asarray(model.Gt)])
    wrench = np.r_[0.0, 0.0, force, moment]
    return np.linalg.lstsq(G, wrench, rcond=None)[0]


def fly_world(plat, seed: int, duration: float = 4.0, real_camera: bool = False):
    world = World(plat, seed=seed, initial_position=(0.0, 0.0, 1.0))
    model = plat.model()
    est = Estimator.from_platform(plat)
    s0 = world.state()
    rng = np.random.default_rng(100 + seed)
    # Initial error drawn from the initial covariance, so that the NEES means something.
    st = est.settings
    e = rng.standard_normal(6)
    est.reset(
        0.0,
        s0[0:3] - st.initial_position_sigma * e[:3],
        qmul(s0[3:7], qexp(-st.initial_attitude_sigma * e[3:])),
    )
    cam_period, next_cam = 1.0 / 60.0, 1.0 / 60.0
    if real_camera:
        specs = [MarkerSpec(i, tuple(p)) for i, p in enumerate(GROUND_MARKERS)]
        camera = GeometricCamera(plat.camera, specs, 0.2, np.random.default_rng(200 + seed))
    rec = []
    cmd = world.command()
    for k in range(int(round(duration / world.timestep))):
        if k % 5 == 0:
            cmd = control(plat, model, world.state(), world.time)
        world.step(cmd)
        for smp in world.pop_imu():
            est.imu(smp.t, smp.gyro, smp.accel)
        t = world.time
        if t + 1e-9 < next_cam:
            continue
        next_cam += cam_period
        x = world.state()
        if real_camera:
            obs = camera.observe(t, x[0:3], x[3:7])
        else:
            vis, pm, qm, cov = marker_measurements(rng, x[None, 0:3], x[None, 3:7], GROUND_MARKERS)
            obs = [
                MarkerObservation(int(i), t, pm[0, i], qm[0, i], cov[0, i], np.zeros((4, 2)))
                for i in np.flatnonzero(vis[0])
            ]
        est.markers(t, obs)
        xe = est.state()
        e = np.r_[x[0:3] - xe[0:3], qerr(xe[3:7], x[3:7])]
        P = est.covariance_body()
        ids = est.marker_ids()
        em = np.c_[
            GROUND_MARKERS[ids] - est.marker_positions(),
            qerr(est.marker_quaternions(), np.tile(Q_ID, (len(ids), 1))),
        ]
        mc = est.marker_covariances()
        rec.append(
            dict(
                n=len(obs),
                pos_err=np.linalg.norm(e[:3]),
                nees=e @ np.linalg.solve(P[:6, :6], e),
                nees_m=np.mean([a @ np.linalg.solve(c, a) for a, c in zip(em, mc, strict=True)])
                if len(ids)
                else np.nan,
                vel_err=np.linalg.norm(x[7:10] - xe[7:10]),
                w_err=np.linalg.norm(x[10:13] - xe[10:13]),
            )
        )
    return rec, est


def test_eskf_on_the_mujoco_world(quadrotor) -> None:
    seeds = range(6)
    runs = [fly_world(quadrotor, seed) for seed in seeds]
    recs = [r for rr, _ in runs for r in rr[30:]]  # after the first 0.5 s
    seen = [r for r in recs if r["n"] >= 2]
    assert len(seen) > 0.8 * len(recs)
    rmse = np.sqrt(np.mean([r["pos_err"] ** 2 for r in seen]))
    assert rmse < 0.05, rmse
    assert np.sqrt(np.mean([r["vel_err"] ** 2 for r in recs])) < 0.1
    assert np.sqrt(np.mean([r["w_err"] ** 2 for r in recs])) < 0.05
    # Consistency on physics (not the filter's random-walk model). The initial error dominates
    # the pose NEES of a run (the world frame is anchored at the start), so the band is that of
    # the average over the runs.
    lo, hi = anees_band(6, len(seeds))
    body = np.mean([np.mean([r["nees"] for r in rr[30:]]) for rr, _ in runs])
    markers = np.mean([np.mean([r["nees_m"] for r in rr[30:]]) for rr, _ in runs])
    assert lo < body < hi, (lo, body, hi)
    assert lo < markers < hi, (lo, markers, hi)
    for _, est in runs:
        st = est.stats
        assert st.nonfinite == st.stale == st.invalid == 0
        assert st.marker_rejected <= 0.03 * st.marker_accepted
        assert st.gyro_rejected <= 0.03 * st.gyro_accepted
        assert st.accel_rejected <= 0.03 * st.accel_accepted


def test_eskf_on_the_mujoco_world_with_the_geometric_camera(quadrotor) -> None:
    """End to end with the project's geometric camera (noisy corners -> IPPE -> covariance).

    Its poses are biased by mm and mrad once averaged (ambiguity of small tags seen frontally;
    see the report), so the map's NEES sits a little above the band; the body is consistent.
    """
    seeds = range(6)
    runs = [fly_world(quadrotor, seed, real_camera=True) for seed in seeds]
    recs = [r for rr, _ in runs for r in rr[30:]]
    seen = [r for r in recs if r["n"] >= 2]
    assert len(seen) > 0.8 * len(recs)
    assert np.sqrt(np.mean([r["pos_err"] ** 2 for r in seen])) < 0.05
    lo, hi = anees_band(6, len(seeds))
    body = np.mean([np.mean([r["nees"] for r in rr[30:]]) for rr, _ in runs])
    markers = np.mean([np.nanmean([r["nees_m"] for r in rr[30:]]) for rr, _ in runs])
    assert lo < body < hi, (lo, body, hi)
    assert markers < 2 * hi, (markers, hi)
    for _, est in runs:
        st = est.stats
        assert st.marker_rejected <= 0.03 * st.marker_accepted
