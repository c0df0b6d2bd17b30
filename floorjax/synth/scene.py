"""Synthetic indoor scenes as pytrees: a rectangular room or corridor with boxes, bins, people and a chessboard.

World frame: ``x, y`` on the floor, ``z`` up, metres; the floor is ``z = 0``, the room spans
``room_min <= (x, y) <= room_max`` and ``0 <= z <= height``. Walls are the four vertical faces of that box (seen
from inside). Obstacles stand on the floor and come in two kinds with fixed capacities (padding rows have
``valid = False``): yawed boxes (:class:`Boxes`) and vertical cylinders (:class:`Cylinders`; a person is a body
cylinder plus a head cylinder). Colours are linear RGB albedo in ``[0, 1]``.

Every scene of either kind has the same array shapes (``MAX_BOXES``, ``MAX_CYLINDERS``, ...), so one compiled
renderer serves all scenes of a given image size; only the presence of a chessboard (and its square counts)
changes the tree structure.

:func:`make_scene` builds a scene deterministically from ``(kind, seed)`` with numpy's PCG64 generator (host
side); :func:`build_scene` builds one from explicit parts (tests, users). :func:`occupancy_map` rasterises the
walls and obstacle footprints exactly (a cell is occupied when it overlaps a footprint or the outside of the room
with positive area).
"""

from __future__ import annotations

import math
from typing import Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from floorjax.core.occupancy import FREE, OCCUPIED, OccupancyMap

MAX_BOXES = 10
MAX_CYLINDERS = 8
MAX_LIGHTS = 4
MAX_DOORS = 8
PATH_POINTS = 256
NOISE_TEXELS = 128

SCENE_KINDS = ("corridor", "room")

# wall ids (also the order of Scene.wall_colour)
WALL_X_MIN, WALL_X_MAX, WALL_Y_MIN, WALL_Y_MAX = 0, 1, 2, 3
CARPET, TILES = 0, 1

_f32 = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731


class Boxes(eqx.Module):
    """Yawed boxes standing in the room, capacity ``b``.

    Fields: ``center (b, 2)`` world xy (m); ``half_size (b, 2)`` half extents along the box's own x/y (m);
    ``z_range (b, 2)`` bottom/top (m); ``yaw (b,)`` radians (box x axis from world x, counter-clockwise);
    ``colour (b, 3)`` albedo; ``valid (b,)`` bool.
    """

    center: Float[Array, "b 2"]
    half_size: Float[Array, "b 2"]
    z_range: Float[Array, "b 2"]
    yaw: Float[Array, " b"]
    colour: Float[Array, "b 3"]
    valid: Bool[Array, " b"]


class Cylinders(eqx.Module):
    """Vertical cylinders (bins, people), capacity ``c``: ``center (c, 2)``, ``radius (c,)``, ``z_range (c, 2)``,
    ``colour (c, 3)``, ``valid (c,)``."""

    center: Float[Array, "c 2"]
    radius: Float[Array, " c"]
    z_range: Float[Array, "c 2"]
    colour: Float[Array, "c 3"]
    valid: Bool[Array, " c"]


class Lights(eqx.Module):
    """Point lights under the ceiling: ``position (l, 3)`` world (m), ``intensity (l,)`` (0 = unused slot)."""

    position: Float[Array, "l 3"]
    intensity: Float[Array, " l"]


class Doors(eqx.Module):
    """Door panels painted on walls (texture only): ``wall (d,)`` int32 wall id (0 x=min, 1 x=max, 2 y=min,
    3 y=max), ``center (d,)`` coordinate along the wall (m; y for x-walls, x for y-walls), ``width (d,)``,
    ``height (d,)`` (m), ``colour (d, 3)``, ``valid (d,)``."""

    wall: Int[Array, " d"]
    center: Float[Array, " d"]
    width: Float[Array, " d"]
    height: Float[Array, " d"]
    colour: Float[Array, "d 3"]
    valid: Bool[Array, " d"]


class FloorTexture(eqx.Module):
    """Two floor materials: carpet (smooth noise) and tiles (grout lines, per-tile shade).

    ``main_material`` (0 carpet, 1 tiles) covers the floor except inside the axis-aligned rectangle
    ``region_min..region_max`` (world xy, m), which has the other material (an empty region has min > max).
    ``noise (n, n)`` is a tileable zero-mean noise image in about ``[-1, 1]`` used by both materials.
    """

    main_material: Int[Array, ""]
    region_min: Float[Array, "2"]
    region_max: Float[Array, "2"]
    carpet_colour: Float[Array, "3"]
    carpet_contrast: Float[Array, ""]
    carpet_texel_m: Float[Array, ""]
    tile_colour: Float[Array, "3"]
    tile_variation: Float[Array, ""]
    grout_colour: Float[Array, "3"]
    tile_size_m: Float[Array, ""]
    grout_m: Float[Array, ""]
    noise: Float[Array, "n n"]


class Chessboard(eqx.Module):
    """A paper chessboard lying on the floor (texture only, z = 0).

    Board frame: origin at the outer corner of square (0, 0), board ``u`` axis at angle ``yaw`` from world x,
    ``v`` axis at ``yaw + 90`` degrees. Square ``(i, j)`` (``i`` along u, ``j`` along v) is black when ``i + j`` is
    even. A white margin of ``margin_m`` surrounds the squares. ``cols x rows`` squares (static) give
    ``(cols - 1) x (rows - 1)`` inner corners, OpenCV ``pattern_size = (cols - 1, rows - 1)``; corner ``(i, j)``
    (0-based) is at board ``((i + 1) s, (j + 1) s)`` and has index ``j * (cols - 1) + i``.

    ``valid`` (bool leaf) False means "no board in this scene": scenes carry a disabled board so that scenes
    with and without one share a tree structure (and a compiled renderer).
    """

    origin: Float[Array, "2"]
    yaw: Float[Array, ""]
    square_m: Float[Array, ""]
    margin_m: Float[Array, ""]
    valid: Bool[Array, ""]
    cols: int = eqx.field(static=True, default=8)
    rows: int = eqx.field(static=True, default=6)

    @property
    def pattern_size(self) -> tuple[int, int]:
        return (self.cols - 1, self.rows - 1)

    @property
    def num_corners(self) -> int:
        return (self.cols - 1) * (self.rows - 1)


class Scene(eqx.Module):
    """A room (or corridor) scene; all fields are arrays (see the module docstring for frames and units).

    Fields: ``room_min (2,)``, ``room_max (2,)``, ``height ()`` (m); ``wall_colour (4, 3)`` by wall id;
    ``ceiling_colour (3,)``; ``baseboard_colour (3,)`` and ``baseboard_m ()`` (a skirting band at the foot of the
    walls); ``floor`` (:class:`FloorTexture`); ``boxes``, ``cylinders``, ``lights``, ``doors``; ``path (k, 2)``
    a closed loop (world xy, m) that keeps clear of the obstacles, used by :func:`~floorjax.synth.path_poses`;
    ``chessboard`` (:class:`Chessboard`; check its ``valid``) or None.
    """

    room_min: Float[Array, "2"]
    room_max: Float[Array, "2"]
    height: Float[Array, ""]
    wall_colour: Float[Array, "4 3"]
    ceiling_colour: Float[Array, "3"]
    baseboard_colour: Float[Array, "3"]
    baseboard_m: Float[Array, ""]
    floor: FloorTexture
    boxes: Boxes
    cylinders: Cylinders
    lights: Lights
    doors: Doors
    path: Float[Array, "k 2"]
    chessboard: Chessboard | None = None


# ----------------------------------------------------------------------------------------------- host builders


def _pad(rows: Sequence[Sequence[float]], cap: int, width: int, name: str) -> np.ndarray:
    if len(rows) > cap:
        raise ValueError(f"{name}: expected at most {cap} entries, got {len(rows)}")
    out = np.zeros((cap, width), np.float32)
    if rows:
        out[: len(rows)] = np.asarray(rows, np.float32).reshape(len(rows), width)
    return out


def make_boxes(specs: Sequence[dict], cap: int = MAX_BOXES) -> Boxes:
    """Boxes from dicts with ``center (x, y)``, ``size (sx, sy, sz)`` (full extents, m), optional ``yaw`` (rad),
    ``z0`` (bottom, default 0) and ``colour`` (albedo, default grey)."""
    n = len(specs)
    if n > cap:
        raise ValueError(f"boxes: expected at most {cap} boxes, got {n}")
    c = _pad([s["center"] for s in specs], cap, 2, "boxes")
    half = _pad([np.asarray(s["size"][:2]) / 2 for s in specs], cap, 2, "boxes")
    z = _pad([(s.get("z0", 0.0), s.get("z0", 0.0) + s["size"][2]) for s in specs], cap, 2, "boxes")
    yaw = _pad([[s.get("yaw", 0.0)] for s in specs], cap, 1, "boxes")[:, 0]
    col = _pad([s.get("colour", (0.5, 0.5, 0.5)) for s in specs], cap, 3, "boxes")
    valid = np.arange(cap) < n
    half[~valid] = 0.0
    return Boxes(_f32(c), _f32(half), _f32(z), _f32(yaw), _f32(col), jnp.asarray(valid))


def make_cylinders(specs: Sequence[dict], cap: int = MAX_CYLINDERS) -> Cylinders:
    """Cylinders from dicts with ``center (x, y)``, ``radius``, ``z_range (z0, z1)`` and optional ``colour``."""
    n = len(specs)
    if n > cap:
        raise ValueError(f"cylinders: expected at most {cap} cylinders, got {n}")
    c = _pad([s["center"] for s in specs], cap, 2, "cylinders")
    r = _pad([[s["radius"]] for s in specs], cap, 1, "cylinders")[:, 0]
    z = _pad([s["z_range"] for s in specs], cap, 2, "cylinders")
    col = _pad([s.get("colour", (0.5, 0.5, 0.5)) for s in specs], cap, 3, "cylinders")
    return Cylinders(_f32(c), _f32(r), _f32(z), _f32(col), jnp.asarray(np.arange(cap) < n))


def make_lights(positions: Sequence[Sequence[float]], intensities: Sequence[float], cap: int = MAX_LIGHTS) -> Lights:
    p = _pad(list(positions), cap, 3, "lights")
    i = _pad([[v] for v in intensities], cap, 1, "lights")[:, 0]
    return Lights(_f32(p), _f32(i))


def make_doors(specs: Sequence[dict], cap: int = MAX_DOORS) -> Doors:
    """Doors from dicts with ``wall`` (id), ``center`` (along the wall, m), ``width``, ``height``, ``colour``."""
    n = len(specs)
    if n > cap:
        raise ValueError(f"doors: expected at most {cap} doors, got {n}")
    wall = np.zeros(cap, np.int32)
    wall[:n] = [s["wall"] for s in specs]
    cen = _pad([[s["center"]] for s in specs], cap, 1, "doors")[:, 0]
    wid = _pad([[s.get("width", 0.9)] for s in specs], cap, 1, "doors")[:, 0]
    hei = _pad([[s.get("height", 2.05)] for s in specs], cap, 1, "doors")[:, 0]
    col = _pad([s.get("colour", (0.45, 0.3, 0.18)) for s in specs], cap, 3, "doors")
    return Doors(jnp.asarray(wall), _f32(cen), _f32(wid), _f32(hei), _f32(col), jnp.asarray(np.arange(cap) < n))


def tileable_noise(rng: np.random.Generator, n: int = NOISE_TEXELS, smooth_texels: float = 1.5) -> np.ndarray:
    """Smooth periodic noise ``(n, n)`` float32, zero mean, unit max-abs (Gaussian-filtered white noise via FFT)."""
    white = rng.standard_normal((n, n))
    f = np.fft.fftfreq(n)
    g = np.exp(-2 * (np.pi * smooth_texels) ** 2 * (f[:, None] ** 2 + f[None, :] ** 2))
    out = np.real(np.fft.ifft2(np.fft.fft2(white) * g))
    out -= out.mean()
    return (out / max(np.abs(out).max(), 1e-12)).astype(np.float32)


def make_floor_texture(
    rng: np.random.Generator,
    *,
    main_material: int = CARPET,
    region_min=(1.0, 1.0),
    region_max=(0.0, 0.0),
    carpet_colour=(0.35, 0.38, 0.5),
    tile_colour=(0.72, 0.7, 0.64),
    grout_colour=(0.42, 0.4, 0.38),
    tile_size_m: float = 0.3,
) -> FloorTexture:
    """Floor texture with a noise image drawn from ``rng`` (defaults: blue-grey carpet everywhere)."""
    return FloorTexture(
        main_material=jnp.asarray(int(main_material), jnp.int32),
        region_min=_f32(region_min), region_max=_f32(region_max),
        carpet_colour=_f32(carpet_colour), carpet_contrast=_f32(0.22), carpet_texel_m=_f32(0.012),
        tile_colour=_f32(tile_colour), tile_variation=_f32(0.08), grout_colour=_f32(grout_colour),
        tile_size_m=_f32(tile_size_m), grout_m=_f32(0.012),
        noise=jnp.asarray(tileable_noise(rng)),
    )


def make_chessboard(origin_xy, yaw: float = 0.0, *, squares: tuple[int, int] = (8, 6), square_m: float = 0.1,
                    margin_m: float | None = None, valid: bool = True) -> Chessboard:
    """A chessboard on the floor with ``squares = (cols, rows)`` squares of ``square_m`` metres (see
    :class:`Chessboard`); the margin defaults to one square. ``valid=False`` gives a disabled board."""
    cols, rows = int(squares[0]), int(squares[1])
    if cols < 3 or rows < 3:
        raise ValueError(f"squares: expected at least 3x3 squares, got {cols}x{rows}")
    if not square_m > 0:
        raise ValueError(f"square_m: expected > 0, got {square_m}")
    margin = square_m if margin_m is None else margin_m
    return Chessboard(_f32(origin_xy), _f32(yaw), _f32(square_m), _f32(margin), jnp.asarray(bool(valid)), cols, rows)


def no_chessboard(squares: tuple[int, int] = (8, 6)) -> Chessboard:
    """A disabled board (``valid = False``): the scene has no chessboard but keeps the common tree structure."""
    return make_chessboard((0.0, 0.0), 0.0, squares=squares, valid=False)


def chessboard_for_pose(pose_xyt, *, distance_m: float = 1.1, squares=(8, 6), square_m: float = 0.1,
                        valid: bool = True) -> Chessboard:
    """A chessboard centred ``distance_m`` ahead of a robot pose, its u axis across the robot's heading (so it
    faces a forward-looking camera squarely)."""
    x, y, th = (float(v) for v in pose_xyt)
    cols, rows = squares
    cx, cy = x + distance_m * math.cos(th), y + distance_m * math.sin(th)
    # u axis = robot's right (-left), v axis = forward...: u at th - 90 deg, v at th - 180? keep right-handed:
    # u = robot right = (sin th, -cos th), v = u rotated +90 = (cos th, sin th) = forward.
    yaw = th - math.pi / 2
    u = np.array([math.cos(yaw), math.sin(yaw)])
    v = np.array([-math.sin(yaw), math.cos(yaw)])
    origin = np.array([cx, cy]) - u * cols * square_m / 2 - v * rows * square_m / 2
    return make_chessboard(origin, yaw, squares=squares, square_m=square_m, valid=valid)


def build_scene(
    room_min=(0.0, 0.0),
    room_max=(6.0, 5.0),
    height: float = 2.6,
    *,
    boxes: Sequence[dict] = (),
    cylinders: Sequence[dict] = (),
    lights: Sequence[tuple[Sequence[float], float]] | None = None,
    doors: Sequence[dict] = (),
    floor: FloorTexture | None = None,
    wall_colour=((0.8, 0.78, 0.72),) * 4,
    ceiling_colour=(0.9, 0.9, 0.88),
    path=None,
    chessboard: Chessboard | None = None,
    seed: int = 0,
) -> Scene:
    """Build a scene from explicit parts (host side). ``lights`` is a list of ``(position, intensity)``; default:
    one light under the ceiling at the room centre. ``path`` defaults to an ellipse-like loop inset from the walls.
    ``seed`` only seeds the floor noise image when ``floor`` is None; ``chessboard`` None gives a disabled board."""
    lo, hi = np.asarray(room_min, float), np.asarray(room_max, float)
    if not (np.all(hi > lo) and height > 0):
        raise ValueError(f"room_min/room_max/height: expected room_max > room_min and height > 0, got {lo}, {hi}, {height}")
    rng = np.random.default_rng(seed)
    if floor is None:
        floor = make_floor_texture(rng)
    if lights is None:
        lights = [((*(lo + hi) / 2, height - 0.05), 1.0)]
    if path is None:
        path = _rounded_rect_path(lo + 0.3 * (hi - lo) / 2, hi - 0.3 * (hi - lo) / 2, 0.2 * float(np.min(hi - lo)))
    wc = np.asarray(wall_colour, np.float32)
    return Scene(
        room_min=_f32(lo), room_max=_f32(hi), height=_f32(height),
        wall_colour=_f32(wc), ceiling_colour=_f32(ceiling_colour),
        baseboard_colour=_f32((0.22, 0.2, 0.19)), baseboard_m=_f32(0.08),
        floor=floor, boxes=make_boxes(list(boxes)), cylinders=make_cylinders(list(cylinders)),
        lights=make_lights([p for p, _ in lights], [i for _, i in lights]), doors=make_doors(list(doors)),
        path=_f32(_resample_closed(np.asarray(path, float), PATH_POINTS)),
        chessboard=no_chessboard() if chessboard is None else chessboard,
    )


# ---------------------------------------------------------------------------------------------- paths


def _rounded_rect_path(lo, hi, radius: float, n: int = 2048) -> np.ndarray:
    """Closed counter-clockwise rounded rectangle, starting mid-bottom heading +x, ``(n, 2)``."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    r = float(min(radius, 0.5 * np.min(hi - lo) - 1e-6))
    x0, y0, x1, y1 = lo[0] + r, lo[1] + r, hi[0] - r, hi[1] - r
    pts = []
    # bottom straight from mid to right, corner, right up, corner, top leftwards, corner, left down, corner, bottom
    segs = [
        ("line", ((x0 + x1) / 2, lo[1]), (x1, lo[1])),
        ("arc", (x1, y0), -np.pi / 2, 0.0),
        ("line", (hi[0], y0), (hi[0], y1)),
        ("arc", (x1, y1), 0.0, np.pi / 2),
        ("line", (x1, hi[1]), (x0, hi[1])),
        ("arc", (x0, y1), np.pi / 2, np.pi),
        ("line", (lo[0], y1), (lo[0], y0)),
        ("arc", (x0, y0), np.pi, 1.5 * np.pi),
        ("line", (x0, lo[1]), ((x0 + x1) / 2, lo[1])),
    ]
    for s in segs:
        if s[0] == "line":
            a, b = np.asarray(s[1]), np.asarray(s[2])
            t = np.linspace(0, 1, 64, endpoint=False)
            pts.append(a + t[:, None] * (b - a))
        else:
            c, a0, a1 = np.asarray(s[1]), s[2], s[3]
            t = np.linspace(a0, a1, 64, endpoint=False)
            pts.append(c + r * np.stack([np.cos(t), np.sin(t)], -1))
    return _resample_closed(np.concatenate(pts), n)


def _resample_closed(pts: np.ndarray, n: int) -> np.ndarray:
    """Resample a closed polyline (first point not repeated) to ``n`` points equally spaced in arc length."""
    p = np.concatenate([pts, pts[:1]])
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.linspace(0.0, s[-1], n, endpoint=False)
    return np.stack([np.interp(t, s, p[:, 0]), np.interp(t, s, p[:, 1])], -1)


def _dist_to_polyline(q: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Distance of points ``(m, 2)`` to a closed polyline ``(k, 2)``."""
    a = path
    b = np.roll(path, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("mkd,kd->mk", q[:, None] - a[None], ab) / np.maximum((ab**2).sum(-1), 1e-12), 0, 1)
    proj = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(q[:, None] - proj, axis=-1).min(axis=1)


# --------------------------------------------------------------------------------------------- generators

_CARPETS = [(0.3, 0.34, 0.48), (0.52, 0.44, 0.34), (0.3, 0.4, 0.32), (0.48, 0.28, 0.26), (0.4, 0.4, 0.42)]
_TILES = [(0.74, 0.72, 0.66), (0.62, 0.6, 0.58), (0.8, 0.76, 0.68), (0.55, 0.5, 0.45)]
_WALLS = [(0.82, 0.8, 0.74), (0.78, 0.8, 0.82), (0.85, 0.82, 0.7), (0.76, 0.8, 0.74)]
_OBJECTS = [(0.55, 0.38, 0.22), (0.2, 0.35, 0.6), (0.7, 0.65, 0.55), (0.25, 0.25, 0.27), (0.65, 0.2, 0.18),
            (0.3, 0.5, 0.3), (0.8, 0.8, 0.8)]
_CLOTHES = [(0.15, 0.18, 0.3), (0.45, 0.1, 0.12), (0.2, 0.2, 0.2), (0.3, 0.4, 0.25), (0.55, 0.5, 0.4)]
_SKIN = [(0.85, 0.66, 0.52), (0.6, 0.42, 0.3), (0.4, 0.28, 0.2)]


def _jitter_colour(rng, c, amount=0.05):
    return tuple(np.clip(np.asarray(c) + rng.uniform(-amount, amount, 3), 0.02, 0.98))


class _Placer:
    """Rejection sampler for obstacle footprints (bounding circles) that keep clear of the path, each other, the
    walls and keep-out discs (e.g. the chessboard)."""

    def __init__(self, rng, lo, hi, path, clearance, keep_out=()):
        self.rng, self.lo, self.hi, self.path, self.clearance = rng, lo, hi, path, clearance
        self.placed: list[tuple[np.ndarray, float]] = list(keep_out)

    def place(self, radius, region_lo, region_hi, tries=200):
        for _ in range(tries):
            c = self.rng.uniform(region_lo, region_hi)
            if np.any(c - radius < self.lo + 0.02) or np.any(c + radius > self.hi - 0.02):
                continue
            if _dist_to_polyline(c[None], self.path)[0] - radius < self.clearance:
                continue
            if any(np.linalg.norm(c - p) < radius + r + 0.15 for p, r in self.placed):
                continue
            self.placed.append((c, radius))
            return c
        return None


def _add_person(rng, placer, region_lo, region_hi, cyls):
    body_r = rng.uniform(0.16, 0.2)
    c = placer.place(body_r, region_lo, region_hi)
    if c is None:
        return
    h = rng.uniform(1.6, 1.85)
    cyls.append(dict(center=c, radius=body_r, z_range=(0.0, h - 0.24), colour=_jitter_colour(rng, _CLOTHES[rng.integers(len(_CLOTHES))])))
    cyls.append(dict(center=c, radius=0.1, z_range=(h - 0.23, h), colour=_SKIN[rng.integers(len(_SKIN))]))


def _add_box(rng, placer, region_lo, region_hi, boxes, *, size_lo=(0.25, 0.25, 0.35), size_hi=(0.7, 0.6, 1.1), yaw=None):
    size = rng.uniform(size_lo, size_hi)
    radius = 0.5 * math.hypot(size[0], size[1])
    c = placer.place(radius, region_lo, region_hi)
    if c is None:
        return
    yaw = rng.choice([0.0, rng.uniform(-np.pi, np.pi)]) if yaw is None else yaw
    boxes.append(dict(center=c, size=tuple(size), yaw=float(yaw), colour=_jitter_colour(rng, _OBJECTS[rng.integers(len(_OBJECTS))])))


def _add_bin(rng, placer, region_lo, region_hi, cyls):
    r = rng.uniform(0.14, 0.22)
    c = placer.place(r, region_lo, region_hi)
    if c is None:
        return
    cyls.append(dict(center=c, radius=r, z_range=(0.0, rng.uniform(0.45, 0.75)), colour=_jitter_colour(rng, _OBJECTS[rng.integers(len(_OBJECTS))])))


def _snap(v, step=0.05):
    return round(v / step) * step


def make_scene(
    kind: str = "room",
    seed: int = 0,
    *,
    chessboard: bool = False,
    board_squares: tuple[int, int] = (8, 6),
    square_m: float = 0.1,
    board_distance_m: float = 1.1,
) -> Scene:
    """A deterministic scene of the given kind from an integer seed (numpy PCG64; same seed -> identical scene).

    Args:
      kind: ``"room"`` (about 5-7 x 4-5.5 m, carpet with a tiled corner, boxes in the middle and along the walls,
        bins, one or two people) or ``"corridor"`` (10-14 x 2-2.6 m, tiles with a carpet mat, doors, boxes and
        bins along the walls, a person).
      seed: non-negative integer.
      chessboard: put a chessboard on the floor ``board_distance_m`` ahead of the path's start pose (the first
        pose of :func:`~floorjax.synth.path_poses`), squarely facing the robot. Without it the scene carries a
        disabled board (``valid = False``) with the same squares, so both share one compiled renderer.
      board_squares: ``(cols, rows)`` squares; inner corners ``(cols - 1) x (rows - 1)``.
      square_m: square size (m).

    Returns:
      :class:`Scene` (room corner at the world origin, walls on multiples of 5 cm).
    """
    if kind not in SCENE_KINDS:
        raise ValueError(f"kind: expected one of {SCENE_KINDS}, got {kind!r}")
    if int(seed) < 0:
        raise ValueError(f"seed: expected a non-negative integer, got {seed}")
    rng = np.random.default_rng([int(seed), SCENE_KINDS.index(kind)])
    if kind == "room":
        lx, ly = _snap(rng.uniform(5.0, 7.0)), _snap(rng.uniform(4.0, 5.5))
        height = float(rng.uniform(2.5, 2.8))
        inset = 1.15
        path = _rounded_rect_path((inset, inset), (lx - inset, ly - inset), 0.6)
    else:
        lx, ly = _snap(rng.uniform(10.0, 14.0)), _snap(rng.uniform(2.0, 2.6))
        height = float(rng.uniform(2.4, 2.7))
        lane = 0.33
        path = _rounded_rect_path((1.0, ly / 2 - lane), (lx - 1.0, ly / 2 + lane), lane)
    lo, hi = np.zeros(2), np.array([lx, ly])
    path = _resample_closed(path, PATH_POINTS)
    start = np.array([path[0, 0], path[0, 1], math.atan2(*(path[1] - path[0])[::-1])])

    board = chessboard_for_pose(start, distance_m=board_distance_m, squares=board_squares, square_m=square_m,
                                valid=bool(chessboard))
    # the board's area stays clear whether or not the board is shown: the same seed gives the same obstacles
    bc = start[:2] + board_distance_m * np.array([math.cos(start[2]), math.sin(start[2])])
    keep_out = [(bc, 0.5 * math.hypot(board_squares[0] + 2, board_squares[1] + 2) * square_m + 0.3)]
    # keep the view of the start (where a board or calibration would be) and the path clear
    placer = _Placer(rng, lo, hi, path, clearance=0.4, keep_out=keep_out)
    boxes: list[dict] = []
    cyls: list[dict] = []
    doors: list[dict] = []
    if kind == "room":
        # middle of the loop
        _add_box(rng, placer, np.array([1.8, 1.8]), np.array([lx - 1.8, ly - 1.8]), boxes,
                 size_lo=(0.5, 0.4, 0.6), size_hi=(1.0, 0.8, 0.9))
        for _ in range(3):  # along the walls
            _add_box(rng, placer, lo + 0.2, hi - 0.2, boxes)
        for _ in range(3):
            _add_bin(rng, placer, lo + 0.2, hi - 0.2, cyls)
        for _ in range(int(rng.integers(1, 3))):
            _add_person(rng, placer, lo + 0.2, hi - 0.2, cyls)
        tile_w, tile_h = rng.uniform(1.6, 2.4), rng.uniform(1.2, 1.8)
        corner = rng.integers(4)
        rx0 = 0.0 if corner in (0, 2) else lx - tile_w
        ry0 = 0.0 if corner in (0, 1) else ly - tile_h
        floor = make_floor_texture(rng, main_material=CARPET, region_min=(rx0, ry0), region_max=(rx0 + tile_w, ry0 + tile_h),
                                   carpet_colour=_jitter_colour(rng, _CARPETS[rng.integers(len(_CARPETS))], 0.03),
                                   tile_colour=_TILES[rng.integers(len(_TILES))], tile_size_m=float(rng.choice([0.3, 0.4, 0.5])))
        lights = [((lx / 3, ly / 2, height - 0.05), 1.0), ((2 * lx / 3, ly / 2, height - 0.05), 0.9)]
        doors.append(dict(wall=int(rng.choice([WALL_Y_MIN, WALL_Y_MAX])), center=float(rng.uniform(1.0, lx - 1.0)), width=0.9, height=2.05))
        wall_colour = [_jitter_colour(rng, _WALLS[rng.integers(len(_WALLS))], 0.02)] * 4
    else:
        for _ in range(4):
            _add_box(rng, placer, lo + 0.15, hi - 0.15, boxes, size_lo=(0.25, 0.2, 0.35), size_hi=(0.6, 0.35, 1.2), yaw=0.0)
        for _ in range(3):
            _add_bin(rng, placer, lo + 0.15, hi - 0.15, cyls)
        _add_person(rng, placer, lo + 0.15, hi - 0.15, cyls)
        # end walls leave room for more
        _add_box(rng, placer, np.array([0.1, 0.1]), np.array([0.8, ly - 0.1]), boxes)
        mat_x = rng.uniform(2.5, lx - 4.0)
        floor = make_floor_texture(rng, main_material=TILES, region_min=(mat_x, 0.0), region_max=(mat_x + rng.uniform(1.2, 2.0), ly),
                                   carpet_colour=_jitter_colour(rng, _CARPETS[rng.integers(len(_CARPETS))], 0.03),
                                   tile_colour=_TILES[rng.integers(len(_TILES))], tile_size_m=float(rng.choice([0.3, 0.4, 0.6])))
        n_l = 3 if lx < 12 else 4
        lights = [((lx * (i + 0.5) / n_l, ly / 2, height - 0.05), 0.9) for i in range(n_l)]
        for i in range(int(rng.integers(3, 6))):
            doors.append(dict(wall=int(rng.choice([WALL_Y_MIN, WALL_Y_MAX])), center=float(rng.uniform(1.0, lx - 1.0)),
                              width=0.9, height=2.05, colour=_jitter_colour(rng, (0.45, 0.3, 0.18), 0.08)))
        wall_colour = [_jitter_colour(rng, _WALLS[rng.integers(len(_WALLS))], 0.02)] * 4
    return Scene(
        room_min=_f32(lo), room_max=_f32(hi), height=_f32(height),
        wall_colour=_f32(np.asarray(wall_colour)), ceiling_colour=_f32((0.9, 0.9, 0.88)),
        baseboard_colour=_f32((0.22, 0.2, 0.19)), baseboard_m=_f32(0.08),
        floor=floor, boxes=make_boxes(boxes), cylinders=make_cylinders(cyls),
        lights=make_lights([p for p, _ in lights], [i for _, i in lights]), doors=make_doors(doors),
        path=_f32(path), chessboard=board,
    )


# ------------------------------------------------------------------------------------------ occupancy map


def occupancy_map(scene: Scene, resolution: float = 0.05, *, margin_m: float = 0.25) -> OccupancyMap:
    """Exact 2-D occupancy map of the walls and obstacles (host side, numpy).

    The grid covers the room plus ``margin_m`` (rounded up to whole cells) on every side; its origin is
    ``room_min - margin``. A cell is occupied (1) when it overlaps, with positive area, the outside of the room
    or the footprint of a valid box (separating-axis test for yawed boxes) or cylinder (closest point of the
    cell to the centre closer than the radius); all other cells are free (0). Chessboard and doors are texture
    only and do not occupy cells. Overlaps thinner than about 1 um (float32 rounding of the scene's coordinates)
    do not count, so a wall at 4.85 m (4.8499999 in float32) leaves the row just inside it free.
    """
    if not resolution > 0:
        raise ValueError(f"resolution: expected > 0, got {resolution}")
    res = float(resolution)
    lo, hi = np.asarray(scene.room_min, float), np.asarray(scene.room_max, float)
    # The scene stores float32, so a wall meant at 4.85 m arrives here as 4.8499999 (float32 rounding, up to half
    # a float32 ulp of the coordinate): every comparison below treats lengths within ``tol`` as equal, so that
    # an edge lying on a cell line (up to float32 rounding) neither occupies the cell beside it nor adds a row.
    # ``tol`` is 1 um, or two float32 ulps of the largest coordinate in the scene when that is larger (from 8 m).
    tol = max(1e-6, 2.0 * float(np.spacing(np.float32(_coordinate_scale(scene)))))
    m = math.ceil((margin_m - tol) / res) * res
    origin = lo - m
    w, h = (int(math.ceil((hi[i] - lo[i] + 2 * m - tol) / res)) for i in range(2))
    ix, iy = np.meshgrid(np.arange(w), np.arange(h), indexing="xy")
    c0x, c0y = origin[0] + ix * res, origin[1] + iy * res  # cell lower corners (float64)
    c1x, c1y = c0x + res, c0y + res
    occ = (c0x < lo[0] - tol) | (c1x > hi[0] + tol) | (c0y < lo[1] - tol) | (c1y > hi[1] + tol)
    b = scene.boxes
    for k in np.flatnonzero(np.asarray(b.valid)):
        cx, cy = np.asarray(b.center[k], float)
        hx, hy = np.asarray(b.half_size[k], float)
        yaw = float(b.yaw[k])
        ca, sa = math.cos(yaw), math.sin(yaw)
        # separating axes: world x, world y, box u, box v
        ex = abs(ca) * hx + abs(sa) * hy  # box half-extent projected on world x
        ey = abs(sa) * hx + abs(ca) * hy
        sep = (c1x <= cx - ex + tol) | (c0x >= cx + ex - tol) | (c1y <= cy - ey + tol) | (c0y >= cy + ey - tol)
        mx, my = (c0x + c1x) / 2 - cx, (c0y + c1y) / 2 - cy
        half_cell = res / 2 * (abs(ca) + abs(sa))  # cell half-extent projected on u (and on v)
        du = mx * ca + my * sa
        dv = -mx * sa + my * ca
        sep |= np.abs(du) >= hx + half_cell - tol
        sep |= np.abs(dv) >= hy + half_cell - tol
        occ |= ~sep
    cyl = scene.cylinders
    for k in np.flatnonzero(np.asarray(cyl.valid)):
        cx, cy = np.asarray(cyl.center[k], float)
        r = float(cyl.radius[k])
        qx = np.clip(cx, c0x, c1x)
        qy = np.clip(cy, c0y, c1y)
        occ |= (qx - cx) ** 2 + (qy - cy) ** 2 < (r - tol) ** 2
    grid = np.where(occ, OCCUPIED, FREE).astype(np.int8)
    return OccupancyMap(jnp.asarray(grid), res, np.array([origin[0], origin[1], 0.0]))


def _coordinate_scale(scene: Scene) -> float:
    """Largest absolute world coordinate among the room corners and the valid obstacle footprints (m)."""
    vals = [np.abs(np.asarray(scene.room_min, float)).max(), np.abs(np.asarray(scene.room_max, float)).max()]
    for part in (scene.boxes, scene.cylinders):
        valid = np.asarray(part.valid)
        if valid.any():
            vals.append(np.abs(np.asarray(part.center, float)[valid]).max())
    return float(max(vals))
