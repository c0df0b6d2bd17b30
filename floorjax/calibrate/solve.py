"""Solvers for the calibration costs (optimistix), and the result they return.

Least squares (:func:`solve_least_squares`, ``solver="lm"`` Levenberg-Marquardt or ``"gn"`` Gauss-Newton) for
residual vectors, :func:`solve_minimise` (BFGS) for scalar costs. Only the ``free`` fields of
:class:`~floorjax.calibrate.params.CalibParams` are optimised (static tuple of names; the others keep the
initial guess's values): a plane observes only ``("height", "pitch", "roll")``.

Solves never raise on data: optimistix runs with ``throw=False`` and :class:`CalibResult` carries its result code
(``converged`` is ``result == successful``; :func:`result_message` turns the code into optimistix's message on the
host). Everything is a pure function of arrays: wrap it in ``jax.jit`` (string/tuple options static) and
``jax.vmap`` it over initial guesses to run many calibrations at once (a vmapped solve iterates until its slowest
member stops; members that have stopped keep their values).
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import optimistix as optx
from jaxtyping import Array, Bool, Float, Int

from floorjax.calibrate.costs import (
    MapObservations,
    half_sq,
    joint_residuals,
    plane_residuals,
)
from floorjax.calibrate.params import FIELDS, PLANE_FIELDS, CalibParams

SOLVERS = ("lm", "gn", "bfgs")


class CalibResult(NamedTuple):
    """Outcome of one calibration (leading axes when vmapped).

    Fields:
      params: the solution (:class:`CalibParams`; non-free fields are the initial guess's).
      cost: final cost ``0.5 |r|^2`` (the mean robust loss, m^2) or the scalar cost for :func:`solve_minimise`.
      initial_cost: the same at the initial guess.
      iterations: int32 solver steps.
      converged: bool, ``result == optimistix.RESULTS.successful`` and a finite cost.
      result: int32 optimistix result code (0 = successful; see :func:`result_message`).
    """

    params: CalibParams
    cost: Float[Array, ""]
    initial_cost: Float[Array, ""]
    iterations: Int[Array, ""]
    converged: Bool[Array, ""]
    result: Int[Array, ""]


def result_message(code) -> str:
    """Host side: optimistix's name and message for a result code (e.g. ``CalibResult.result``)."""
    code = int(code)
    for name, item in optx.RESULTS._name_to_item.items():
        if int(item._value) == code:
            msg = optx.RESULTS[item]
            return name if not msg else f"{name}: {msg}"
    return f"unknown result code {code}"


def _check_free(free) -> tuple[str, ...]:
    free = tuple(free)
    bad = [k for k in free if k not in FIELDS]
    if bad or not free or len(set(free)) != len(free):
        raise ValueError(f"free: expected distinct names from {FIELDS}, got {free!r}")
    return free


def _split(init: CalibParams, free):
    return {k: getattr(init, k) for k in free}


def _merge(init: CalibParams, y: dict) -> CalibParams:
    return init.replace(**y)


def _finish(sol, init, y0_cost, cost_of):
    params = _merge(init, sol.value)
    cost = cost_of(params)
    ok = (sol.result == optx.RESULTS.successful) & jnp.isfinite(cost)
    return CalibResult(params, cost, y0_cost, jnp.asarray(sol.stats["num_steps"], jnp.int32), ok,
                       jnp.asarray(sol.result._value, jnp.int32))


def _solver(name: str, rtol, atol):
    if name == "lm":
        return optx.LevenbergMarquardt(rtol=rtol, atol=atol)
    if name == "gn":
        return optx.GaussNewton(rtol=rtol, atol=atol)
    if name == "bfgs":
        return optx.BFGS(rtol=rtol, atol=atol)
    raise ValueError(f"solver: expected one of {SOLVERS}, got {name!r}")


def solve_least_squares(residual_fn: Callable[[CalibParams, object], Float[Array, " m"]], init: CalibParams, args=None,
                        *, free=PLANE_FIELDS, solver: str = "lm", rtol: float = 1e-6, atol: float = 1e-8,
                        max_steps: int = 100) -> CalibResult:
    """Minimise ``0.5 |residual_fn(params, args)|^2`` over the ``free`` fields, from ``init``.

    Args:
      residual_fn: pure ``(params, args) -> (m,)``; pass a module-level function (a new lambda per call
        retraces under jit).
      init: initial guess (unbatched; vmap this function for many).
      args: data pytree for ``residual_fn``.
      free: static tuple of field names to optimise.
      solver: ``"lm"`` (Levenberg-Marquardt), ``"gn"`` (Gauss-Newton) or ``"bfgs"`` (static).
      rtol, atol: optimistix step/cost tolerances (defaults suit float32: tighter ones can stall on a one-ulp
        oscillation and report ``nonlinear_max_steps_reached``); max_steps: iteration cap (static).

    Returns:
      :class:`CalibResult` (a failed solve has ``converged = False`` and its result code).
    """
    free = _check_free(free)
    cost_of = lambda p: half_sq(residual_fn(p, args))  # noqa: E731
    fn = lambda y, a: residual_fn(_merge(init, y), a)  # noqa: E731
    sol = optx.least_squares(fn, _solver(solver, rtol, atol), _split(init, free), args, max_steps=max_steps,
                             throw=False)
    return _finish(sol, init, cost_of(init), cost_of)


def solve_minimise(cost_fn: Callable[[CalibParams, object], Float[Array, ""]], init: CalibParams, args=None, *,
                   free=PLANE_FIELDS, rtol: float = 1e-6, atol: float = 1e-8, max_steps: int = 200) -> CalibResult:
    """Minimise a scalar cost ``cost_fn(params, args)`` over the ``free`` fields with BFGS (``optimistix.minimise``)."""
    free = _check_free(free)
    cost_of = lambda p: cost_fn(p, args)  # noqa: E731
    fn = lambda y, a: cost_fn(_merge(init, y), a)  # noqa: E731
    sol = optx.minimise(fn, optx.BFGS(rtol=rtol, atol=atol), _split(init, free), args, max_steps=max_steps,
                        throw=False)
    return _finish(sol, init, cost_of(init), cost_of)


# ------------------------------------------------------------------------------------------- ready-made solves


class _PlaneArgs(NamedTuple):
    points: Float[Array, "n 3"]
    valid: Bool[Array, " n"]
    scale: Float[Array, ""]


def _plane_fn(loss):
    def fn(p, a: _PlaneArgs):
        return plane_residuals(p, a.points, a.valid, loss=loss, scale=a.scale)

    return fn


_PLANE_FNS = {loss: _plane_fn(loss) for loss in ("linear", "huber", "cauchy", "support")}


def calibrate_plane(init: CalibParams, points: Float[Array, "n 3"], valid: Bool[Array, " n"], *,
                    loss: str = "linear", scale=0.02, solver: str = "lm", max_steps: int = 100) -> CalibResult:
    """Height, pitch and roll from floor points (cost (a)); yaw, x, y are kept from ``init`` (not observable).

    Args:
      init: initial guess; points: ``(n, 3)`` camera-frame floor points (m); valid: ``(n,)``.
      loss: ``"linear" | "huber" | "cauchy" | "support"`` (static, see
        :func:`floorjax.calibrate.costs.robust_residual`); scale: robust scale (m).
    """
    if loss not in _PLANE_FNS:
        raise ValueError(f"loss: expected one of {tuple(_PLANE_FNS)}, got {loss!r}")
    args = _PlaneArgs(points, valid, jnp.asarray(scale, points.dtype))
    return solve_least_squares(_PLANE_FNS[loss], init, args, free=PLANE_FIELDS, solver=solver, max_steps=max_steps)


def calibrate_plane_annealed(init: CalibParams, points, valid, *, scales=(0.3, 0.1, 0.03), final_scale=0.01,
                             solver: str = "lm", max_steps: int = 100) -> CalibResult:
    """Robust plane calibration from *unlabelled* points (floor plus walls, obstacles).

    One-sided ``"support"`` solves (Cauchy above the plane, a stiff penalty below it: the floor is the plane
    the scene stands on) with a decreasing scale (graduated non-convexity, ``lax.scan`` over ``scales`` in m),
    each starting from the last, then one symmetric Cauchy solve at ``final_scale`` (unbiased by the noise of
    the floor points). The wide first scale pulls the plane onto the lowest dominant structure from a start that
    is several degrees off; the last ignores everything more than a few centimetres away. ``iterations`` is the
    total, ``converged`` that of the final solve, ``cost`` the final solve's."""
    scales = jnp.asarray(scales, points.dtype)

    def stage(carry, c):
        p, it = carry
        r = calibrate_plane(p, points, valid, loss="support", scale=c, solver=solver, max_steps=max_steps)
        return (r.params, it + r.iterations), r.initial_cost

    (params, iters), first_costs = jax.lax.scan(stage, (init, jnp.int32(0)), scales)
    last = calibrate_plane(params, points, valid, loss="cauchy", scale=final_scale, solver=solver, max_steps=max_steps)
    return last._replace(iterations=iters + last.iterations, initial_cost=first_costs[0])


class _JointArgs(NamedTuple):
    floor_points: Float[Array, "n 3"]
    floor_valid: Bool[Array, " n"]
    obs: MapObservations
    field: object
    plane_scale: Float[Array, ""]
    map_scale: Float[Array, ""]
    map_weight: Float[Array, ""]


def _joint(p, a: _JointArgs):
    return joint_residuals(p, a.floor_points, a.floor_valid, a.obs, a.field, plane_loss="huber",
                           plane_scale=a.plane_scale, map_loss="cauchy", map_scale=a.map_scale, map_weight=a.map_weight)


def calibrate_map(init: CalibParams, floor_points, floor_valid, obs: MapObservations, field, *,
                  free=FIELDS, plane_scale=0.02, map_scale=0.1, map_weight=1.0, solver: str = "lm",
                  max_steps: int = 100) -> CalibResult:
    """All six extrinsics from a sequence with known poses and a map: the plane cost of the floor points (Huber)
    stacked with the map-alignment cost of the structure points (Cauchy), see
    :func:`floorjax.calibrate.costs.joint_residuals`.

    Args:
      init: initial guess; floor_points ``(n, 3)`` / floor_valid ``(n,)``: camera-frame floor points of any frames
        (the floor is the same plane in every frame); obs: :class:`MapObservations`; field: the map's
        :class:`~floorjax.localize.distance_field.DistanceField`; free: static field names.
    """
    dt = floor_points.dtype
    args = _JointArgs(floor_points, floor_valid, obs, field, jnp.asarray(plane_scale, dt), jnp.asarray(map_scale, dt),
                      jnp.asarray(map_weight, dt))
    return solve_least_squares(_joint, init, args, free=free, solver=solver, max_steps=max_steps)
