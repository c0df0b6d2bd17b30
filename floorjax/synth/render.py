"""A JAX ray caster for the synthetic scenes: RGB, Kinect-like depth and exact ground truth for one frame.

Every pixel centre ``(u, v)`` casts the ray ``d_cam = ((u - cx) / fx, (v - cy) / fy, 1)`` (camera frame, x right,
y down, z forward) from the camera centre; in the world it is ``o + t R d_cam`` so the ray parameter ``t`` *is*
the camera z-depth. The nearest hit among the room's faces (floor ``z = 0``, ceiling, four walls), the boxes and
the cylinders gives depth, label and normal. All rays are processed together (``vmap`` inside ``lax.map`` over
chunks of rays to bound memory); there is no Python loop over pixels.

Shading: albedo (floor carpet/tiles/chessboard, walls with skirting and doors, ceiling with light panels,
obstacle colours) times the irradiance of the scene's point lights (Lambert, inverse-square-like fall-off, hard
shadows from shadow rays against the obstacles) plus ambient light, times a soft contact shadow on the floor near
obstacle footprints; then gamma 2.2 and 8-bit sensor noise.

Depth (Kinect model): ``depth = z + sigma(z) N(0, 1)`` with ``sigma(z) = a + b (z - z0)^2`` (a = 0.0012 m,
b = 0.0019 m^-1, z0 = 0.4 m), NaN ("no reading") for ``z`` outside ``[min_range_m, max_range_m]``, at grazing
incidence (angle between ray and surface normal above ``grazing_deg``) and at a random ``dropout`` fraction of
pixels. ``depth_true`` is the exact z-depth of every pixel.

Labels (uint8): 0 none, 1 floor, 2 wall, 3 ceiling, 4 obstacle. The chessboard is paper on the floor: label 1.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, UInt8

from floorjax.core.camera import Intrinsics, RGBDFrame, in_image, pixel_grid, project
from floorjax.core.geometry import Plane
from floorjax.core.mount import (
    CameraExtrinsics,
    camera_extrinsics_to_floor_plane,
    camera_to_world,
    invert_transform,
)
from floorjax.core.pose import Pose2
from floorjax.synth.scene import CARPET, Chessboard, FloorTexture, Scene

LABEL_NONE, LABEL_FLOOR, LABEL_WALL, LABEL_CEILING, LABEL_OBSTACLE = 0, 1, 2, 3, 4
LABEL_NAMES = {0: "none", 1: "floor", 2: "wall", 3: "ceiling", 4: "obstacle"}

_EPS_T = 1e-5
_INF = jnp.inf
_f32 = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731


def kinect_intrinsics(width: int = 640, height: int = 480) -> Intrinsics:
    """Kinect-like intrinsics scaled to ``width x height`` (fx = 525 w / 640, fy = 525 h / 480, cx = w / 2,
    cy = h / 2; equals :meth:`Intrinsics.kinect` at 640x480)."""
    if width <= 0 or height <= 0:
        raise ValueError(f"width/height: expected positive sizes, got {width}x{height}")
    return Intrinsics(525.0 * width / 640.0, 525.0 * height / 480.0, width / 2.0, height / 2.0, int(width), int(height))


class RenderConfig(eqx.Module):
    """Sensor and shading knobs. Numeric fields are array leaves (sweepable); ``supersample``, ``shadows`` and
    ``chunk`` are static (they change shapes or the traced program).

    Fields:
      depth_sigma_a, depth_sigma_b, depth_z0: Kinect noise ``sigma(z) = a + b (z - z0)^2`` (m).
      min_range_m, max_range_m: readings outside are NaN.
      grazing_deg: readings with incidence angle above this are NaN.
      dropout: fraction of pixels with no reading at random.
      rgb_noise: std of 8-bit colour noise (levels).
      ambient, exposure, light_falloff_m: shading (irradiance = ambient + sum I cos / (1 + (r / falloff)^2)).
      contact_shadow, contact_shadow_m: strength and length scale of the floor darkening near obstacles.
      supersample: rays per pixel side for the colour image (1 = one ray per pixel; 2 = 2x2 box-filtered).
      shadows: cast shadow rays.
      chunk: rays per vmapped chunk inside ``lax.map`` (memory bound; results do not depend on it).
    """

    depth_sigma_a: Float[Array, ""] = eqx.field(converter=_f32, default=0.0012)
    depth_sigma_b: Float[Array, ""] = eqx.field(converter=_f32, default=0.0019)
    depth_z0: Float[Array, ""] = eqx.field(converter=_f32, default=0.4)
    min_range_m: Float[Array, ""] = eqx.field(converter=_f32, default=0.45)
    max_range_m: Float[Array, ""] = eqx.field(converter=_f32, default=4.0)
    grazing_deg: Float[Array, ""] = eqx.field(converter=_f32, default=85.0)
    dropout: Float[Array, ""] = eqx.field(converter=_f32, default=0.002)
    rgb_noise: Float[Array, ""] = eqx.field(converter=_f32, default=1.5)
    ambient: Float[Array, ""] = eqx.field(converter=_f32, default=0.3)
    exposure: Float[Array, ""] = eqx.field(converter=_f32, default=1.0)
    light_falloff_m: Float[Array, ""] = eqx.field(converter=_f32, default=2.6)
    contact_shadow: Float[Array, ""] = eqx.field(converter=_f32, default=0.55)
    contact_shadow_m: Float[Array, ""] = eqx.field(converter=_f32, default=0.12)
    supersample: int = eqx.field(static=True, default=1)
    shadows: bool = eqx.field(static=True, default=True)
    chunk: int = eqx.field(static=True, default=8192)

    @classmethod
    def noise_free(cls, **kw) -> "RenderConfig":
        """No depth noise, no dropout, no colour noise (ranges and grazing limits still apply)."""
        base = dict(depth_sigma_a=0.0, depth_sigma_b=0.0, dropout=0.0, rgb_noise=0.0)
        base.update(kw)
        return cls(**base)


def depth_sigma(z, cfg: RenderConfig):
    """Kinect depth noise std (m) at z-depth ``z`` (m): ``a + b (z - z0)^2``."""
    return cfg.depth_sigma_a + cfg.depth_sigma_b * (z - cfg.depth_z0) ** 2


class BoardTruth(eqx.Module):
    """Chessboard ground truth of one frame (``n`` inner corners, order of :class:`~floorjax.synth.Chessboard`).

    ``corners_world (n, 3)`` (m, z = 0), ``corners_cam (n, 3)`` (camera frame, m), ``corners_uv (n, 2)`` pixels
    (0 where behind the camera), ``visible (n,)``: the board is valid, the corner is in front of the camera,
    inside the image and not hidden by an obstacle."""

    corners_world: Float[Array, "n 3"]
    corners_cam: Float[Array, "n 3"]
    corners_uv: Float[Array, "n 2"]
    visible: Bool[Array, " n"]


class SynthFrame(eqx.Module):
    """One rendered frame with exact ground truth (a leading time axis when stacked).

    Fields:
      rgb: ``(h, w, 3)`` uint8, RGB order.
      depth: ``(h, w)`` float32 m (camera z), Kinect-like noise, NaN = no reading.
      depth_true: ``(h, w)`` float32 m, exact z-depth of the first hit for every pixel (no noise, no limits).
      floor_mask: ``(h, w)`` bool, the pixel's ray hits the floor first (chessboard included).
      labels: ``(h, w)`` uint8 (0 none, 1 floor, 2 wall, 3 ceiling, 4 obstacle).
      floor_plane: the floor in the camera frame (unit normal up, offset = camera height).
      camera_to_world: ``(4, 4)`` ``T_world_cam``.
      pose: the robot's :class:`Pose2` in the world.
      board: :class:`BoardTruth` (all ``visible`` False for a disabled board), or None when the scene's
        ``chessboard`` is None.
    """

    rgb: UInt8[Array, "h w 3"]
    depth: Float[Array, "h w"]
    depth_true: Float[Array, "h w"]
    floor_mask: Bool[Array, "h w"]
    labels: UInt8[Array, "h w"]
    floor_plane: Plane
    camera_to_world: Float[Array, "4 4"]
    pose: Pose2
    board: BoardTruth | None = None

    def rgbd(self, intr: Intrinsics) -> RGBDFrame:
        """The sensor part as an :class:`RGBDFrame` (noisy depth)."""
        return RGBDFrame(self.rgb, self.depth, intr)


# ------------------------------------------------------------------------------------- intersections (per ray)


def _safe_inv(d):
    par = jnp.abs(d) < 1e-12
    return jnp.where(par, 0.0, 1.0 / jnp.where(par, 1.0, d)), par


def _slab(o, d, lo, hi):
    """Entry/exit parameters of a ray against the slab ``lo <= x <= hi`` (broadcasting)."""
    inv, par = _safe_inv(d)
    t1, t2 = (lo - o) * inv, (hi - o) * inv
    inside = (o >= lo) & (o <= hi)
    tmin = jnp.where(par, jnp.where(inside, -_INF, _INF), jnp.minimum(t1, t2))
    tmax = jnp.where(par, jnp.where(inside, _INF, -_INF), jnp.maximum(t1, t2))
    return tmin, tmax


def _room_hit(o, d, scene: Scene):
    """Exit of the ray from the room box (seen from inside): ``(t, axis, positive)``."""
    lo = jnp.concatenate([scene.room_min, jnp.zeros(1)])
    hi = jnp.concatenate([scene.room_max, scene.height[None]])
    inv, par = _safe_inv(d)
    t_axis = jnp.where(d > 0, (hi - o) * inv, (lo - o) * inv)
    t_axis = jnp.where(par, _INF, t_axis)
    axis = jnp.argmin(t_axis)
    return t_axis[axis], axis, d[axis] > 0


def _box_hits(o, d, scene: Scene):
    """Entry parameter ``(b,)`` of the ray against every box (inf = miss)."""
    bx = scene.boxes
    c, s = jnp.cos(bx.yaw), jnp.sin(bx.yaw)
    rx, ry = o[0] - bx.center[:, 0], o[1] - bx.center[:, 1]
    ox, oy = rx * c + ry * s, -rx * s + ry * c
    dx, dy = d[0] * c + d[1] * s, -d[0] * s + d[1] * c
    tminx, tmaxx = _slab(ox, dx, -bx.half_size[:, 0], bx.half_size[:, 0])
    tminy, tmaxy = _slab(oy, dy, -bx.half_size[:, 1], bx.half_size[:, 1])
    tminz, tmaxz = _slab(o[2], d[2], bx.z_range[:, 0], bx.z_range[:, 1])
    tnear = jnp.maximum(jnp.maximum(tminx, tminy), tminz)
    tfar = jnp.minimum(jnp.minimum(tmaxx, tmaxy), tmaxz)
    hit = bx.valid & (tnear <= tfar) & (tnear > _EPS_T)
    return jnp.where(hit, tnear, _INF)


def _cylinder_hits(o, d, scene: Scene):
    """Entry parameter ``(c,)`` of the ray against every vertical cylinder (inf = miss)."""
    cy = scene.cylinders
    ox, oy = o[0] - cy.center[:, 0], o[1] - cy.center[:, 1]
    a = d[0] ** 2 + d[1] ** 2
    b = 2.0 * (ox * d[0] + oy * d[1])
    cc = ox**2 + oy**2 - cy.radius**2
    disc = b * b - 4.0 * a * cc
    ok = (disc >= 0) & (a > 1e-12)
    sq = jnp.sqrt(jnp.where(ok, disc, 0.0))
    t_side = (-b - sq) / (2.0 * jnp.where(a > 1e-12, a, 1.0))
    z_side = o[2] + t_side * d[2]
    side = ok & (t_side > _EPS_T) & (z_side >= cy.z_range[:, 0]) & (z_side <= cy.z_range[:, 1])
    inv_z, par_z = _safe_inv(d[2])
    above = o[2] > cy.z_range[:, 1]
    below = o[2] < cy.z_range[:, 0]
    z_cap = jnp.where(above, cy.z_range[:, 1], cy.z_range[:, 0])
    t_cap = (z_cap - o[2]) * inv_z
    px, py = ox + t_cap * d[0], oy + t_cap * d[1]
    cap = (~par_z) & ((above & (d[2] < 0)) | (below & (d[2] > 0))) & (t_cap > _EPS_T) & (px**2 + py**2 <= cy.radius**2)
    t = jnp.minimum(jnp.where(side, t_side, _INF), jnp.where(cap, t_cap, _INF))
    return jnp.where(cy.valid, t, _INF)


def _obstacle_hit(o, d, scene: Scene):
    """Nearest obstacle: ``(t, normal (3,), colour (3,))``, ``t = inf`` when none.

    The normal is recomputed for the chosen primitive only, from the hit point in its local frame: the face
    whose (relative) distance from the centre is largest."""
    bx, cy = scene.boxes, scene.cylinders
    nb = bx.valid.shape[0]
    t_all = jnp.concatenate([_box_hits(o, d, scene), _cylinder_hits(o, d, scene)])
    k = jnp.argmin(t_all)
    t = t_all[k]
    p = o + jnp.where(jnp.isfinite(t), t, 0.0) * d
    # box k (clipped index): local coordinates relative to its half sizes
    kb = jnp.minimum(k, nb - 1)
    c, s = jnp.cos(bx.yaw[kb]), jnp.sin(bx.yaw[kb])
    rx, ry = p[0] - bx.center[kb, 0], p[1] - bx.center[kb, 1]
    zc, hz = 0.5 * (bx.z_range[kb, 0] + bx.z_range[kb, 1]), 0.5 * (bx.z_range[kb, 1] - bx.z_range[kb, 0])
    q = jnp.stack([rx * c + ry * s, -rx * s + ry * c, p[2] - zc])
    hh = jnp.stack([bx.half_size[kb, 0], bx.half_size[kb, 1], hz])
    rel = jnp.abs(q) / jnp.where(hh > 0, hh, 1.0)
    ax = jnp.argmax(rel)
    sg = jnp.where(q[ax] >= 0, 1.0, -1.0)
    nl = jnp.where(jnp.arange(3) == ax, sg, 0.0)
    n_box = jnp.stack([nl[0] * c - nl[1] * s, nl[0] * s + nl[1] * c, nl[2]])
    # cylinder k - nb (clipped index): cap when the hit is on the top/bottom disc
    kc = jnp.clip(k - nb, 0, cy.valid.shape[0] - 1)
    rr = jnp.where(cy.radius[kc] > 0, cy.radius[kc], 1.0)
    vx, vy = (p[0] - cy.center[kc, 0]) / rr, (p[1] - cy.center[kc, 1]) / rr
    on_top = jnp.abs(p[2] - cy.z_range[kc, 1]) < 1e-4
    on_bot = jnp.abs(p[2] - cy.z_range[kc, 0]) < 1e-4
    radial = vx * vx + vy * vy
    cap = (on_top | on_bot) & (radial < 1.0 - 1e-4)
    n_cyl = jnp.where(cap, jnp.stack([0.0, 0.0, jnp.where(on_top, 1.0, -1.0)]), jnp.stack([vx, vy, 0.0]))
    n = jnp.where(k < nb, n_box, n_cyl)
    colour = jnp.where(k < nb, bx.colour[kb], cy.colour[kc])
    return t, n, colour


def _occluded(o, d, scene: Scene, t_max):
    """True when an obstacle lies on the segment ``o + t d``, ``0 < t < t_max``."""
    t = jnp.minimum(jnp.min(_box_hits(o, d, scene), initial=_INF), jnp.min(_cylinder_hits(o, d, scene), initial=_INF))
    return t < t_max


# ------------------------------------------------------------------------------------------------- textures


def _hash2(i, j):
    """Per-cell hash in [0, 1) of int32 cell indices (wrapping uint32 arithmetic)."""
    ui = jax.lax.bitcast_convert_type(i.astype(jnp.int32), jnp.uint32)
    uj = jax.lax.bitcast_convert_type(j.astype(jnp.int32), jnp.uint32)
    h = ui * jnp.uint32(0x8DA6B343) ^ uj * jnp.uint32(0xD8163841)
    h = (h ^ (h >> 13)) * jnp.uint32(0x2C1B3C6D)
    h = h ^ (h >> 16)
    return (h & jnp.uint32(0xFFFFFF)).astype(jnp.float32) / 16777216.0


def _sample_noise(noise, u, v):
    """Bilinear, periodic lookup of the noise image at texel coordinates ``(u, v)``."""
    n = noise.shape[0]
    u0, v0 = jnp.floor(u), jnp.floor(v)
    fu, fv = u - u0, v - v0
    i0 = jnp.mod(u0.astype(jnp.int32), n)
    j0 = jnp.mod(v0.astype(jnp.int32), n)
    i1, j1 = jnp.mod(i0 + 1, n), jnp.mod(j0 + 1, n)
    a = noise[j0, i0] * (1 - fu) + noise[j0, i1] * fu
    b = noise[j1, i0] * (1 - fu) + noise[j1, i1] * fu
    return a * (1 - fv) + b * fv


def _floor_albedo(xy, tex: FloorTexture, board: Chessboard | None):
    x, y = xy[0], xy[1]
    nf = _sample_noise(tex.noise, x / tex.carpet_texel_m, y / tex.carpet_texel_m)
    nc = _sample_noise(tex.noise, x / (9.0 * tex.carpet_texel_m) + 37.3, y / (9.0 * tex.carpet_texel_m) + 11.1)
    carpet = tex.carpet_colour * (1.0 + tex.carpet_contrast * (0.65 * nf + 0.35 * nc))
    q = xy / tex.tile_size_m
    cell = jnp.floor(q)
    f = q - cell
    gd = jnp.minimum(f, 1.0 - f) * tex.tile_size_m
    grout = jnp.any(gd < 0.5 * tex.grout_m)
    shade = 1.0 + tex.tile_variation * (2.0 * _hash2(cell[0], cell[1]) - 1.0)
    tile = tex.tile_colour * shade * (1.0 + 0.05 * nf)
    tile = jnp.where(grout, tex.grout_colour * (1.0 + 0.1 * nf), tile)
    in_region = jnp.all(xy >= tex.region_min) & jnp.all(xy <= tex.region_max)
    mat = jnp.where(in_region, 1 - tex.main_material, tex.main_material)
    col = jnp.where(mat == CARPET, carpet, tile)
    if board is not None:
        c, s = jnp.cos(board.yaw), jnp.sin(board.yaw)
        rel = xy - board.origin
        bu, bv = rel[0] * c + rel[1] * s, -rel[0] * s + rel[1] * c
        wu, wv = board.cols * board.square_m, board.rows * board.square_m
        m = board.margin_m
        outer = (bu >= -m) & (bu <= wu + m) & (bv >= -m) & (bv <= wv + m)
        inside = (bu >= 0) & (bu < wu) & (bv >= 0) & (bv < wv)
        i = jnp.floor(bu / board.square_m).astype(jnp.int32)
        j = jnp.floor(bv / board.square_m).astype(jnp.int32)
        black = inside & (jnp.mod(i + j, 2) == 0)
        paper = jnp.where(black, 0.05, 0.88) * jnp.ones(3)
        col = jnp.where(outer & board.valid, paper, col)
    return col


def _wall_albedo(p, wall, scene: Scene):
    along = jnp.where(wall < 2, p[1], p[0])
    z = p[2]
    tex = scene.floor.noise
    base = scene.wall_colour[wall] * (1.0 + 0.025 * _sample_noise(tex, along / 0.04, z / 0.04))
    dr = scene.doors
    off = jnp.abs(along - dr.center)
    on = dr.valid & (dr.wall == wall) & (off < dr.width / 2) & (z < dr.height)
    frame = on & ((off > dr.width / 2 - 0.05) | (z > dr.height - 0.05))
    door_col = jnp.where(frame[:, None], 0.6 * dr.colour, dr.colour)
    k = jnp.argmax(on)
    col = jnp.where(on[k], door_col[k], base)
    skirting = (~on[k]) & (z < scene.baseboard_m)
    return jnp.where(skirting, scene.baseboard_colour, col)


def _contact_factor(xy, scene: Scene, cfg: RenderConfig):
    """Soft darkening of the floor next to obstacle footprints (ambient occlusion stand-in), in (0, 1]."""
    bx = scene.boxes
    c, s = jnp.cos(bx.yaw), jnp.sin(bx.yaw)
    rx, ry = xy[0] - bx.center[:, 0], xy[1] - bx.center[:, 1]
    u, v = rx * c + ry * s, -rx * s + ry * c
    du = jnp.maximum(jnp.abs(u) - bx.half_size[:, 0], 0.0)
    dv = jnp.maximum(jnp.abs(v) - bx.half_size[:, 1], 0.0)
    db = jnp.where(bx.valid & (bx.z_range[:, 0] < 0.05), jnp.sqrt(du**2 + dv**2 + 1e-12), _INF)
    cy = scene.cylinders
    dc = jnp.sqrt((xy[0] - cy.center[:, 0]) ** 2 + (xy[1] - cy.center[:, 1]) ** 2 + 1e-12) - cy.radius
    dc = jnp.where(cy.valid & (cy.z_range[:, 0] < 0.05), jnp.maximum(dc, 0.0), _INF)
    dist = jnp.minimum(jnp.min(db), jnp.min(dc))
    return 1.0 - cfg.contact_shadow * jnp.exp(-dist / cfg.contact_shadow_m)


# ------------------------------------------------------------------------------------------------ tracing


class _RayOut(NamedTuple):
    t: Array  # () first-hit parameter = camera z-depth
    label: Array  # () int32
    cos_inc: Array  # () |cos| of the angle between ray and surface normal
    colour: Array  # (3,) linear colour (before gamma)


def _trace(o, d, scene: Scene, cfg: RenderConfig) -> _RayOut:
    """Trace one ray ``o + t d`` (world frame): first hit, label, incidence and shaded linear colour."""
    t_room, axis, positive = _room_hit(o, d, scene)
    t_obs, n_obs, col_obs = _obstacle_hit(o, d, scene)
    is_obs = t_obs < t_room
    t = jnp.where(is_obs, t_obs, t_room)
    p = o + t * d
    # room face: label, wall id, inward normal
    room_label = jnp.where(axis == 2, jnp.where(positive, LABEL_CEILING, LABEL_FLOOR), LABEL_WALL)
    wall = jnp.where(axis == 0, jnp.where(positive, 1, 0), jnp.where(positive, 3, 2))
    n_room = -jnp.where(positive, 1.0, -1.0) * jax.nn.one_hot(axis, 3)
    label = jnp.where(is_obs, LABEL_OBSTACLE, room_label).astype(jnp.int32)
    n = jnp.where(is_obs, n_obs, n_room)

    floor_c = _floor_albedo(p[:2], scene.floor, scene.chessboard)
    wall_c = _wall_albedo(p, wall, scene)
    ceil_c = scene.ceiling_colour
    obj_c = col_obs * (1.0 + 0.04 * _sample_noise(scene.floor.noise, (p[0] + p[1]) / 0.03, p[2] / 0.03))
    albedo = jnp.select(
        [label == LABEL_FLOOR, label == LABEL_WALL, label == LABEL_CEILING], [floor_c, wall_c, ceil_c], obj_c
    )

    pe = p + 1e-3 * n
    lights = scene.lights

    dl = lights.position - pe  # (l, 3), all lights at once
    dist = jnp.sqrt(jnp.sum(dl * dl, axis=-1) + 1e-12)
    lam = jnp.maximum(dl @ n / dist, 0.0)
    if cfg.shadows:
        vis = jnp.where(jax.vmap(lambda dli: _occluded(pe, dli, scene, 1.0))(dl), 0.0, 1.0)
    else:
        vis = jnp.ones_like(lam)
    direct = jnp.sum(lights.intensity * lam * vis / (1.0 + (dist / cfg.light_falloff_m) ** 2))
    irradiance = cfg.ambient + direct
    irradiance = irradiance * jnp.where(label == LABEL_FLOOR, _contact_factor(p[:2], scene, cfg), 1.0)
    colour = albedo * irradiance * cfg.exposure
    # light panels on the ceiling are emissive
    panel = (label == LABEL_CEILING) & jnp.any(
        (lights.intensity > 0) & jnp.all(jnp.abs(p[:2] - lights.position[:, :2]) < 0.3, axis=-1)
    )
    colour = jnp.where(panel, jnp.ones(3), colour)
    cos_inc = jnp.abs(jnp.dot(n, d)) / jnp.sqrt(jnp.sum(d * d))
    return _RayOut(t, label, cos_inc, colour)


def _trace_many(o, dirs, scene: Scene, cfg: RenderConfig) -> _RayOut:
    """Trace rays ``dirs (n, 3)`` from one origin, ``cfg.chunk`` rays at a time (vmap inside lax.map)."""
    n = dirs.shape[0]
    chunk = max(1, min(cfg.chunk, n))
    n_chunks = -(-n // chunk)
    pad = n_chunks * chunk - n  # pad to whole chunks: one compiled body, no remainder copy
    d = jnp.concatenate([dirs, jnp.broadcast_to(dirs[:1], (pad, 3))]) if pad else dirs
    out = jax.lax.map(jax.vmap(lambda di: _trace(o, di, scene, cfg)), d.reshape(n_chunks, chunk, 3))
    return jax.tree_util.tree_map(lambda a: a.reshape(n_chunks * chunk, *a.shape[2:])[:n], out)


def _camera_rays(intr: Intrinsics, supersample: int):
    """Camera-frame ray directions with z = 1 for pixel centres (or an ``s x s`` sub-grid), ``(h*s, w*s, 3)``."""
    h, w = intr.height, intr.width
    uv = pixel_grid(h, w)
    if supersample > 1:
        off = (jnp.arange(supersample, dtype=jnp.float32) + 0.5) / supersample - 0.5
        uv = _subgrid(uv, off)
    x = (uv[..., 0] - intr.cx) / intr.fx
    y = (uv[..., 1] - intr.cy) / intr.fy
    return jnp.stack([x, y, jnp.ones_like(x)], -1)


def _subgrid(base, off):
    """``base (h, w, 2)`` pixel centres -> ``(h*s, w*s, 2)`` sub-pixel sample positions."""
    h, w, _ = base.shape
    s = off.shape[0]
    u = base[:, None, :, None, 0] + off[None, None, None, :]
    v = base[:, None, :, None, 1] + off[None, :, None, None]
    u, v = jnp.broadcast_arrays(u, v)
    return jnp.stack([u, v], -1).reshape(h * s, w * s, 2)


def _mix32(x):
    """murmur3's 32-bit finaliser (a bijective avalanche mix)."""
    x = x ^ (x >> 16)
    x = x * jnp.uint32(0x85EBCA6B)
    x = x ^ (x >> 13)
    x = x * jnp.uint32(0xC2B2AE35)
    return x ^ (x >> 16)


def _sensor_noise(key, shape):
    """Standard normal noise of ``shape`` from a counter-based hash of the key's data (Box-Muller).

    Sensor noise only: a murmur3-style mix of (element index, key words) instead of ``jax.random.normal`` keeps the
    renderer's compile time down (threefry's unrolled rounds dominated it). Deterministic in the key."""
    words = jax.random.key_data(key).reshape(-1).astype(jnp.uint32)
    n = 1
    for s in shape:
        n *= s
    i = jnp.arange(2 * n, dtype=jnp.uint32)
    x = i * jnp.uint32(0x9E3779B9)
    for k in range(words.shape[0]):  # static: 2 words for threefry keys
        x = _mix32(x ^ words[k] + jnp.uint32(0x632BE5AB * (k + 1) & 0xFFFFFFFF))
    x = _mix32(x)
    u = ((x >> 8).astype(jnp.float32) + 0.5) * (1.0 / 16777216.0)  # (0, 1)
    u1, u2 = u[:n], u[n:]
    z = jnp.sqrt(-2.0 * jnp.log(u1)) * jnp.cos(2.0 * jnp.pi * u2)
    return z.reshape(shape)


def _normal_cdf(z):
    return 0.5 * (1.0 + jax.lax.erf(z / jnp.sqrt(2.0).astype(jnp.float32)))


def _to_uint8(colour_linear, noise):
    srgb = jnp.clip(colour_linear, 0.0, 1.0) ** (1.0 / 2.2) * 255.0
    return jnp.clip(jnp.round(srgb + noise), 0, 255).astype(jnp.uint8)


def board_truth(board: Chessboard, scene: Scene, t_world_cam, intr: Intrinsics) -> BoardTruth:
    """Chessboard corners of a frame: world, camera frame, pixels, visibility (see :class:`BoardTruth`)."""
    pw = chessboard_corners_world(board)
    t_cam_world = invert_transform(t_world_cam)
    pc = pw @ t_cam_world[:3, :3].T + t_cam_world[:3, 3]
    uv, in_front = project(pc, intr)
    o = t_world_cam[:3, 3]
    hidden = jax.vmap(lambda q: _occluded(o, q - o, scene, 1.0 - 1e-6))(pw)
    return BoardTruth(pw, pc, uv, board.valid & in_front & in_image(uv, intr) & ~hidden)


def chessboard_corners_world(board: Chessboard) -> Float[Array, "n 3"]:
    """Inner corners in the world ``(n, 3)`` (z = 0), index ``j * (cols - 1) + i`` for corner ``(i, j)``."""
    i = jnp.arange(1, board.cols, dtype=jnp.float32)
    j = jnp.arange(1, board.rows, dtype=jnp.float32)
    jj, ii = jnp.meshgrid(j, i, indexing="ij")
    bu, bv = (ii * board.square_m).reshape(-1), (jj * board.square_m).reshape(-1)
    c, s = jnp.cos(board.yaw), jnp.sin(board.yaw)
    x = board.origin[0] + bu * c - bv * s
    y = board.origin[1] + bu * s + bv * c
    return jnp.stack([x, y, jnp.zeros_like(x)], -1)


def render_frame(
    key, scene: Scene, pose: Pose2, extrinsics: CameraExtrinsics, intr: Intrinsics, cfg: RenderConfig
) -> SynthFrame:
    """Render one frame from the camera on a robot at ``pose`` (pure; wrap in ``jax.jit``).

    Args:
      key: PRNG key for the sensor noise (depth noise, dropout, colour noise).
      scene: the :class:`Scene`.
      pose: robot pose ``xyt (3,)`` in the world.
      extrinsics: camera mount (:class:`CameraExtrinsics`, unbatched).
      intr: intrinsics; ``width``/``height`` (static) set the image size.
      cfg: :class:`RenderConfig`.

    Returns:
      :class:`SynthFrame` with images ``(h, w)`` and exact ground truth.
    """
    h, w = intr.height, intr.width
    noise = _sensor_noise(key, (h, w, 6))  # N(0, 1): depth, dropout (as a uniform), r, g, b
    t_wc = camera_to_world(pose, extrinsics)
    r, o = t_wc[:3, :3], t_wc[:3, 3]
    rays_cam = _camera_rays(intr, 1).reshape(h * w, 3)
    out = _trace_many(o, rays_cam @ r.T, scene, cfg)
    z = out.t.reshape(h, w)
    label = out.label.reshape(h, w)
    if cfg.supersample > 1:
        s = cfg.supersample
        sub = _camera_rays(intr, s).reshape(h * s * w * s, 3)
        col = _trace_many(o, sub @ r.T, scene, cfg).colour.reshape(h, s, w, s, 3).mean(axis=(1, 3))
    else:
        col = out.colour.reshape(h, w, 3)
    rgb = _to_uint8(col, cfg.rgb_noise * noise[..., 2:5])

    cos_graze = jnp.cos(cfg.grazing_deg * jnp.pi / 180.0)
    reading = (
        jnp.isfinite(z)
        & (z >= cfg.min_range_m)
        & (z <= cfg.max_range_m)
        & (out.cos_inc.reshape(h, w) >= cos_graze)
        & (_normal_cdf(noise[..., 1]) >= cfg.dropout)
    )
    z_safe = jnp.where(jnp.isfinite(z), z, 0.0)
    noisy = z_safe + depth_sigma(z_safe, cfg) * noise[..., 0]
    depth = jnp.where(reading, noisy, jnp.nan).astype(jnp.float32)

    plane = camera_extrinsics_to_floor_plane(extrinsics.height_m, extrinsics.pitch_deg, extrinsics.roll_deg)
    board = None if scene.chessboard is None else board_truth(scene.chessboard, scene, t_wc, intr)
    return SynthFrame(
        rgb=rgb, depth=depth, depth_true=z.astype(jnp.float32), floor_mask=label == LABEL_FLOOR,
        labels=label.astype(jnp.uint8), floor_plane=plane, camera_to_world=t_wc, pose=pose, board=board,
    )
