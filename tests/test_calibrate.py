"""Calibration: geometry vs floorjax.core.mount, gradients (jacfwd / jacrev / finite differences in x64), finite
gradients at degenerate points, recovery vs scipy.optimize.least_squares and vs analytic truth, vmap == loop over
initial guesses, failures reported, and the CLI on a rendered sequence."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize
from helpers import assert_close

from floorjax import calibrate as C
from floorjax.calibrate.sequence import calibrate_depth_sequence
from floorjax.core import mount as rig
from floorjax.core.geometry import Plane
from floorjax.core.occupancy import OccupancyMap

DEG = np.pi / 180


def _closed_form_plane(h, p_deg, r_deg):
    """numpy transcription of the documented floor plane (rig's module docstring)."""
    p, r = p_deg * DEG, r_deg * DEG
    return np.array([-np.sin(r) * np.cos(p), -np.cos(r) * np.cos(p), -np.sin(p)]), h


def _floor_points(rng, params_np, n=600, noise=0.003):
    """Camera-frame floor points of a camera at (h, pitch, roll) (numpy, from the closed form): sample on the
    floor plane in front of the camera."""
    nrm, h = _closed_form_plane(*params_np)
    # orthonormal basis of the plane: project camera z (forward) and x onto it
    fwd = np.array([0.0, 0.0, 1.0]) - nrm[2] * nrm
    fwd /= np.linalg.norm(fwd)
    side = np.cross(nrm, fwd)
    foot = -h * nrm  # the camera's foot point on the floor
    a = rng.uniform(0.6, 3.5, n)
    b = rng.uniform(-1.2, 1.2, n)
    pts = foot + a[:, None] * fwd + b[:, None] * side
    return pts + rng.normal(0, noise, pts.shape)


# ------------------------------------------------------------------------------------------------ geometry


def test_floor_plane_matches_synth_rig(rng):
    h, p, r, y = rng.uniform(0.3, 1.2, 5), rng.uniform(-20, 60, 5), rng.uniform(-15, 15, 5), rng.uniform(-30, 30, 5)
    par = C.CalibParams.from_degrees(h, p, r, y, 0.1, -0.2)  # a batch of 5: leaves broadcast
    pl = C.floor_plane(par)
    ref = rig.camera_extrinsics_to_floor_plane(h, p, r)
    nrm, d = _closed_form_plane(h[:, None], p[:, None], r[:, None])
    assert_close(pl.normal, ref.normal, atol=1e-6)
    assert_close(pl.normal, np.concatenate(nrm, axis=1), atol=1e-6)
    assert_close(pl.offset, h, atol=1e-6)
    ext = rig.CameraExtrinsics(h, p, r, y, 0.1 + 0 * h, -0.2 + 0 * h)
    assert_close(C.camera_to_robot(par), rig.camera_to_robot(ext), atol=1e-6)
    back = C.from_floor_plane(pl)
    assert_close(back.to_vector()[:, :3], par.to_vector()[:, :3], atol=1e-5)
    hb, pb, rb = rig.floor_plane_to_camera_extrinsics(pl)  # rig's own inverse agrees
    assert_close(jnp.stack([hb, pb, rb]), jnp.stack(par.degrees()[:3]), atol=1e-3)
    assert_close(C.CalibParams.from_extrinsics(par.to_extrinsics()).to_vector(), par.to_vector(), atol=1e-5)


def test_yaw_and_offset_do_not_change_the_plane():
    a = C.floor_plane(C.CalibParams.from_degrees(0.7, 25.0, 3.0))
    b = C.floor_plane(C.CalibParams.from_degrees(0.7, 25.0, 3.0, 40.0, 0.3, -0.1))
    assert_close(a.normal, b.normal, atol=1e-7)
    assert_close(a.offset, b.offset, atol=1e-7)


def test_from_floor_plane_flips_and_renormalises():
    par = C.CalibParams.from_degrees(0.9, 30.0, -4.0)
    pl = C.floor_plane(par)
    flipped = Plane(-2.0 * pl.normal, -2.0 * pl.offset)  # same plane, other orientation, scaled
    assert_close(C.from_floor_plane(flipped).to_vector(), par.to_vector(), atol=1e-5)


# ------------------------------------------------------------------------------------------- gradients (x64)


def _jacobians(f, x, eps):
    """jacfwd, jacrev and central finite differences of ``f`` at ``x``, all inside one jit (x64 caller)."""

    @jax.jit
    def all3(x):
        e = eps * jnp.eye(x.size, dtype=x.dtype)
        fd = (jax.vmap(f)(x + e) - jax.vmap(f)(x - e)) / (2 * eps)  # (k, m)
        return jax.jacfwd(f)(x), jax.jacrev(f)(x), fd.T, f(x)

    return all3(x)


def _small_map():
    """A 3 m x 2.5 m room (walls one cell thick) with a box, 5 cm cells, origin at (-1, -1)."""
    g = np.zeros((50, 60), np.int8)
    g[:, :2] = g[:, -2:] = 1
    g[:2, :] = g[-2:, :] = 1
    g[20:28, 35:41] = 1
    return OccupancyMap(g, 0.05, np.array([-1.0, -1.0, 0.0]))


def test_plane_residual_gradients_x64(rng):
    with jax.enable_x64(True):
        pts = jnp.asarray(_floor_points(rng, (0.6, 28.0, 2.0), n=40, noise=0.05))
        valid = jnp.asarray(rng.random(40) < 0.8)
        x0 = C.CalibParams.from_degrees(0.65, 24.0, -1.0, 5.0, 0.1, 0.0).to_vector()

        def f(v):  # the three losses stacked: one compile
            q = C.CalibParams.from_vector(v)
            return jnp.concatenate([C.plane_residuals(q, pts, valid, loss=loss, scale=0.02) for loss in C.LOSSES])

        jf, jr, fd, fx = _jacobians(f, x0, 1e-6)
        assert jf.dtype == jnp.float64
        assert_close(jf, jr, rtol=1e-10, atol=1e-12)
        assert_close(jf, fd, rtol=1e-6, atol=1e-8)
        assert np.all(np.asarray(jf[:, 3:]) == 0)  # yaw, x, y unobservable from a plane
        assert np.all(np.abs(np.asarray(jf[:, :3])).sum(axis=0) > 0)
        assert_close(fx, f(x0), rtol=1e-12, atol=1e-14)  # jit == eager


def test_map_residual_gradients_x64(rng):
    with jax.enable_x64(True):
        field = C.signed_distance_field(_small_map())
        pts = jnp.asarray(np.c_[rng.uniform(-1, 1, (2, 30, 2)), rng.uniform(1.0, 3.0, (2, 30, 1))])
        obs = C.MapObservations(pts, jnp.ones((2, 30), bool), jnp.asarray([[0.5, 0.2, 0.3], [0.7, 0.1, 0.5]]))
        x0 = C.CalibParams.from_degrees(0.5, 15.0, 1.0, 3.0, 0.05, -0.02).to_vector()

        def f(v):
            return C.map_residuals(C.CalibParams.from_vector(jnp.asarray(v)), obs, field, loss="cauchy", scale=0.1)

        jf, jr, fd, _ = _jacobians(f, x0, 1e-7)
        assert_close(jf, jr, rtol=1e-9, atol=1e-12)
        # bilinear: FD agrees except for the rare point that sits on a cell boundary; demand most rows agree
        rows_ok = np.all(np.isclose(np.asarray(jf), fd, rtol=1e-4, atol=1e-6), axis=1)
        assert rows_ok.mean() > 0.95, rows_ok.mean()
        assert np.any(np.abs(np.asarray(jf)[:, 3:]) > 0)  # the map observes yaw and x/y


def test_finite_gradients_at_degenerate_points():
    with jax.enable_x64(True):
        field = C.signed_distance_field(_small_map())

        @jax.jit
        def grads():
            out = {}
            r = jnp.array([0.0, 1e-9, 0.02, 5.0, -3.0])  # robust residuals at 0, at the kink, far away
            for loss in C.LOSSES:
                out[loss] = jax.vmap(jax.grad(lambda q: C.robust_residual(q, loss, 0.02)))(r)
            x0 = C.CalibParams.from_degrees(0.6, 20.0, 0.0).to_vector()
            res = lambda v, m: C.plane_residuals(C.CalibParams.from_vector(v), jnp.zeros((5, 3)), m, loss="cauchy")  # noqa: E731
            out["empty"] = jax.jacrev(res)(x0, jnp.zeros(5, bool))  # an empty mask
            obs = C.MapObservations(jnp.full((1, 3, 3), 50.0), jnp.array([[True, True, False]]), jnp.zeros((1, 3)))
            out["off_map"] = jax.jacrev(lambda v: C.map_residuals(C.CalibParams.from_vector(v), obs, field))(x0)
            for i, n in enumerate(([0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, -1.0, 0.0])):  # zero normal, straight down
                out[f"plane{i}"] = jax.jacrev(lambda nn: C.from_floor_plane(Plane(nn, jnp.asarray(0.5))).to_vector())(
                    jnp.asarray(n))
            down = C.CalibParams.from_degrees(0.6, 90.0, 0.0).to_vector()
            out["down"] = jax.jacrev(lambda v: C.from_floor_plane(C.floor_plane(C.CalibParams.from_vector(v))).to_vector())(down)
            return out

        out = grads()
        for k, g in out.items():
            assert np.all(np.isfinite(np.asarray(g))), (k, g)
        assert np.all(np.asarray(out["empty"]) == 0)


# ------------------------------------------------------------------------------------------------- solves


@pytest.fixture(scope="module")
def plane_problem():
    rng = np.random.default_rng(3)
    truth = (0.8, 30.0, 2.0)
    pts = _floor_points(rng, truth, n=800)
    return truth, pts


_plane_jit = jax.jit(C.calibrate_plane, static_argnames=("loss", "solver", "max_steps"))


def test_plane_solve_matches_scipy_and_truth(plane_problem):
    truth, pts = plane_problem
    init = C.CalibParams.from_degrees(truth[0] + 0.05, truth[1] - 5.0, truth[2] + 5.0)
    res = _plane_jit(init, jnp.asarray(pts, jnp.float32), jnp.ones(len(pts), bool))
    assert bool(res.converged) and int(res.result) == 0
    assert float(res.cost) < float(res.initial_cost)

    def fun(v):  # numpy transcription of the residual, degrees
        nrm, h = _closed_form_plane(v[0], v[1], v[2])
        return pts @ nrm + h

    ref = scipy.optimize.least_squares(fun, [truth[0] + 0.05, truth[1] - 5.0, truth[2] + 5.0], method="lm").x
    got = np.asarray(jnp.stack(res.params.degrees()[:3]))
    assert_close(got, ref, atol=2e-4)
    assert abs(got[0] - truth[0]) < 0.01 and np.all(np.abs(got[1:] - truth[1:]) < 0.5)


def test_vmap_over_initial_guesses_equals_loop_and_failure_is_reported(plane_problem):
    truth, pts = plane_problem
    p = jnp.asarray(pts, jnp.float32)
    v = jnp.ones(len(pts), bool)
    h0 = jnp.array([0.75, 0.85, 0.8, jnp.nan])  # the last start is NaN: that member must fail, not the batch
    inits = C.CalibParams.from_degrees(h0, jnp.array([25.0, 35.0, 27.0, 30.0]), jnp.array([-3.0, 7.0, 0.0, 0.0]))
    batch = jax.jit(jax.vmap(lambda q: C.calibrate_plane(q, p, v)))(inits)
    conv = np.asarray(batch.converged)
    assert conv[:3].all() and not conv[3]
    assert C.result_message(batch.result[3]) != "successful"
    assert C.result_message(batch.result[0]) == "successful"
    for i in range(3):
        one = _plane_jit(jax.tree_util.tree_map(lambda a: a[i], inits), p, v)
        assert_close(batch.params.to_vector()[i], one.params.to_vector(), atol=1e-5)
        # a vmapped loop runs until its slowest member stops; the count may differ by the final check step
        assert abs(int(batch.iterations[i]) - int(one.iterations)) <= 1


def test_bfgs_route_agrees_with_least_squares(plane_problem):
    truth, pts = plane_problem
    p, v = jnp.asarray(pts, jnp.float32), jnp.ones(len(pts), bool)
    init = C.CalibParams.from_degrees(0.85, 25.0, 7.0)
    cost = lambda q, a: C.half_sq(C.plane_residuals(q, a[0], a[1]))  # noqa: E731
    res = jax.jit(lambda q: C.solve_minimise(cost, q, (p, v)))(init)
    ls = _plane_jit(init, p, v)
    assert bool(res.converged)
    assert_close(res.params.to_vector(), ls.params.to_vector(), atol=2e-4)


def test_map_solve_recovers_yaw_and_offset(rng):
    """Structure points sampled on the small map's wall and box faces, seen from 6 poses by a camera with known
    extrinsics (numpy transforms, independent of the solver), recovered from an offset start."""
    omap = _small_map()
    field = C.signed_distance_field(omap)
    truth = C.CalibParams.from_degrees(0.6, 25.0, 1.0, 4.0, 0.12, -0.05)
    # surfaces: inner wall faces x = -0.9, x = 1.9, y = -0.9, y = 1.4; box faces x = 0.75, 1.05, y = 0.0, 0.4
    segs = [((-0.9, -0.9), (-0.9, 1.4)), ((1.9, -0.9), (1.9, 1.4)), ((-0.9, -0.9), (1.9, -0.9)),
            ((-0.9, 1.4), (1.9, 1.4)), ((0.75, 0.0), (0.75, 0.4)), ((1.05, 0.0), (1.05, 0.4)),
            ((0.75, 0.0), (1.05, 0.0)), ((0.75, 0.4), (1.05, 0.4))]
    poses = np.array([[0.0, 0.0, 0.2], [0.2, 0.5, 1.0], [-0.3, 0.8, 2.5], [0.4, -0.3, -1.2], [1.2, 1.0, -2.0],
                      [0.0, 0.3, 3.0]])
    t_rc = np.asarray(C.camera_to_robot(truth), np.float64)
    n = 200
    pts, valid = np.zeros((len(poses), n, 3)), np.zeros((len(poses), n), bool)
    for k, (x, y, th) in enumerate(poses):
        s = [segs[i] for i in rng.integers(0, len(segs), 4 * n)]
        u = rng.random(4 * n)
        w = np.array([(a[0] + ui * (b[0] - a[0]), a[1] + ui * (b[1] - a[1])) for (a, b), ui in zip(s, u)])
        pw = np.c_[w, rng.uniform(0.05, 0.8, 4 * n)]
        c, sn = np.cos(th), np.sin(th)
        pr = np.c_[c * (pw[:, 0] - x) + sn * (pw[:, 1] - y), -sn * (pw[:, 0] - x) + c * (pw[:, 1] - y), pw[:, 2]]
        pc = (pr - t_rc[:3, 3]) @ t_rc[:3, :3]
        keep = np.flatnonzero(pc[:, 2] > 0.3)[:n]  # in front of the camera
        pts[k, : len(keep)], valid[k, : len(keep)] = pc[keep], True
    obs = C.MapObservations(jnp.asarray(pts, jnp.float32), jnp.asarray(valid), jnp.asarray(poses, jnp.float32))
    floor = jnp.asarray(_floor_points(rng, (0.6, 25.0, 1.0), n=300, noise=0.002), jnp.float32)
    init = C.CalibParams.from_degrees(0.65, 22.0, 3.0, 0.0, 0.0, 0.0)
    res = jax.jit(lambda q: C.calibrate_map(q, floor, jnp.ones(300, bool), obs, field))(init)
    assert bool(res.converged)
    got = np.asarray(jnp.stack(res.params.degrees()))
    want = np.asarray(jnp.stack(truth.degrees()))
    assert abs(got[0] - want[0]) < 0.01 and np.all(np.abs(got[1:3] - want[1:3]) < 0.5)
    assert abs(got[3] - want[3]) < 0.5, got  # yaw (deg)
    assert np.all(np.abs(got[4:] - want[4:]) < 0.01), got  # x, y (m)


def test_signed_distance_field_zero_on_surfaces():
    field = C.signed_distance_field(_small_map())
    from floorjax.localize.distance_field import lookup

    # inner face of the left wall is x = -0.9 (cells 0, 1 occupied), of the box x = 0.75
    d = lookup(field, jnp.array([[-0.9, 0.3], [0.75, 0.2], [-0.8, 0.3], [-0.95, 0.3]]))
    assert_close(d[:2], [0.0, 0.0], atol=1e-6)
    assert_close(d[2:], [0.1, -0.05], atol=1e-6)


def test_bad_arguments():
    with pytest.raises(ValueError, match="free"):
        C.solve_least_squares(lambda p, a: jnp.zeros(2), C.CalibParams(), free=("height", "bogus"))
    with pytest.raises(ValueError, match="loss"):
        C.calibrate_plane(C.CalibParams(), jnp.zeros((3, 3)), jnp.ones(3, bool), loss="l1")
    with pytest.raises(ValueError, match="cost"):
        calibrate_depth_sequence(jax.random.key(0), jnp.zeros((1, 4, 4)), None, C.CalibParams(), cost="laser")


# --------------------------------------------------------------------------------------------------- CLI


@pytest.fixture(scope="module")
def synth_folder(tmp_path_factory):
    from floorjax.synth import RenderConfig, kinect_intrinsics, make_scene
    from floorjax.synth.folder import write_sequence
    from floorjax.synth.sequence import make_sequence

    out = tmp_path_factory.mktemp("calib") / "seq"
    scene = make_scene("room", 4)
    ext = rig.CameraExtrinsics(0.95, 33.0, -2.5, 0.0, 0.0, 0.0)
    seq = make_sequence(jax.random.key(4), scene, 2, intrinsics=kinect_intrinsics(64, 48), extrinsics=ext,
                        cfg=RenderConfig(shadows=False), step_m=0.3, scene_kind="room", seed=4)
    write_sequence(out, seq)
    return out, (0.95, 33.0, -2.5)


def test_cli_plane_recovers_unseen_calibration(synth_folder, capsys):
    from floorjax.cli import main

    folder, (h, p, r) = synth_folder
    rc = main(["calibrate", str(folder), "--init", f"{h + 0.05},{p - 5},{r + 5}", "--json", "--stride", "1"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert set(out) == {"height_m", "pitch_deg", "roll_deg", "yaw_deg", "x_m", "y_m", "cost", "iterations", "converged",
                        "structure_points", "few_structure_points", "solver"}
    assert out["converged"] is True
    assert abs(out["height_m"] - h) < 0.01, out
    assert abs(out["pitch_deg"] - p) < 0.5 and abs(out["roll_deg"] - r) < 0.5, out


def test_cli_bad_folder(tmp_path, capsys):
    from floorjax.cli import main

    assert main(["calibrate", str(tmp_path / "missing")]) == 2
    assert "calibrate" in capsys.readouterr().err
