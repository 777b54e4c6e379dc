"""Scene model → Mitsuba scene + the ``tachyon`` integrator.

The compiler decides how each primitive kind is represented (spec-driven choices are
documented in :mod:`tachyon2mi.compile.geometry`) and fills the tables the integrator
gathers from. It needs a Mitsuba variant to be set (see :mod:`tachyon2mi.render`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .. import model
from ..errors import SceneError
from .geometry import K_SPHERE, K_STRI, K_TRI, K_VCSTRI, build as build_geometry
from .materials import TextureTable, build_table


class NotSupported(SceneError):
    """A feature the scene uses that this version cannot render yet."""


@dataclass
class Compiled:
    scene: object                # mi.Scene
    integrator: object           # TachyonIntegrator
    bsdf: object                 # TachyonBSDF (the one texture table)
    table: TextureTable
    width: int
    height: int
    spp: int
    shapes: int
    primitives: int
    origin: np.ndarray
    info: dict = field(default_factory=dict)


def _texfunc_evaluators(table: TextureTable, scene: model.Scene, warn):
    """Build the Dr.Jit evaluators of the non-constant texture functions."""
    if not table.functions:
        return []
    try:
        from .. import texfuncs
    except ImportError as e:          # pragma: no cover - the module ships with the package
        raise NotSupported(f"texture functions are not available in this build ({e})")
    images = {im.name: im for im in scene.images}
    out = []
    for k, tex in enumerate(table.functions, start=1):
        image = None
        if tex.texfunc in (7, 8, 9, 10):
            image = _texture_image(tex, images, warn)
        out.append((k, texfuncs.build(tex, image)))
    return out


def _texture_image(tex: model.Texture, images: dict, warn):
    if tex.image in images:
        data = images[tex.image].data
        return data if tex.texfunc == 10 else data[0]
    from .. import images as imgload
    if tex.image_path is None:
        return imgload.stand_in()
    res = imgload.load_texture_image(tex.image_path)
    if isinstance(res, imgload.StandIn):
        if warn is not None:
            warn(res.message, tex.loc)
        return res.data
    return res


def _lights(scene: model.Scene, origin):
    from ..plugins.engine.common import LightSpec
    out = []
    for l in scene.lights:
        if isinstance(l, model.DirectionalLight):
            out.append(LightSpec("directional", np.asarray(l.direction, np.float64),
                                 np.asarray(l.color), None, None, 0.0, 0.0))
        else:
            att = None
            if l.attenuation is not None:
                a = l.attenuation
                att = (a.constant, a.linear, a.quadratic)
            deg = 3.1415926 / 180.0
            out.append(LightSpec("point", np.asarray(l.center, np.float64) - origin,
                                 np.asarray(l.color), att,
                                 None if l.spot_direction is None else np.asarray(l.spot_direction),
                                 l.falloff_start * deg, l.falloff_end * deg))
    return out


INNER_MAX = 16      # longest inner list for which the search may stop on a primitive
INNER_MAX_PRIMS = 200_000   # more proxied primitives: no inner lists (compile time)


def _neighbour_tables(tables, g, built, table, warn, grid: bool = False) -> None:
    """Neighbour lists of the proxied primitives (spheres, then cylinders) as "self ids"
    (sphere index, or cylinder index | CYL_SELF); the integrator tests them analytically.

    ``nb_*``: for A, every B whose proxy may contain a point of A's surface: a ray leaving
    A may start inside B's proxy and meet B before any proxy face (only primitives that
    spawn mirror rays need them). ``in_*``: for A, every C whose surface may lie inside
    A's proxy. Once the search accepts A's exact surface, a nearer one lies between A's
    proxy face and A, inside A's proxy: testing A's inner list then ends the search
    without another traversal. That is allowed (``in_stop``) only where no other kind of
    primitive (triangle, box, ring) reaches into A's proxy and the list is
    at most INNER_MAX long (a large sphere among many small ones keeps traversing).
    ``grid``: the spheres are found through the sphere grid, not the mesh: they own lists
    (a ray leaving one may start inside a cylinder's proxy) but are in none.
    """
    from .geometry import CYL_SELF, OPAQUE, proxy_neighbours
    from ..plugins import backend as be
    S, C = len(g.spheres), len(built.cyl_base)
    P = S + C
    sr = g.spheres.radius.astype(np.float64)
    present = np.zeros(S, bool)              # drawn: not zero-radius, not a dropped copy
    present[built.opaque_spheres] = True
    present[built.single_spheres] = True
    cen = [g.spheres.center - built.origin]
    surf = [np.where(present, sr, 0.0)]
    reach = built.sphere_reach
    ext = [np.where(present, reach, 0.0)]
    ok = [present]
    if C:
        half = 0.5 * built.cyl_len.astype(np.float64)
        cen.append(built.cyl_base + 0.5 * built.cyl_len[:, None] * built.cyl_axis)
        rr = built.cyl_rad.astype(np.float64)
        surf.append(np.hypot(half, rr))
        ext.append(np.hypot(half, rr * 1.3))
        ok.append((rr > 0) & (half > 0))
    # every other bounded surface, by its bounding sphere
    m = built.mesh
    if m is not None:
        if len(m.other_tris):
            v = m.other_tris.astype(np.float64)              # (F, 3, 3)
            c = v.mean(axis=1)
            # float32 positions: a margin, so that a face touching a proxy counts
            r = np.linalg.norm(v - c[:, None, :], axis=2).max(axis=1)
            r = r * (1 + 1e-5) + 1e-6 * (1 + np.abs(c).max(axis=1))
            cen.append(c); surf.append(r); ext.append(r); ok.append(np.zeros(len(c), bool))
    # (lights' RAD spheres are tested after every search, so they never hold one up)
    cen, surf, ext, ok = (np.concatenate(a) for a in (cen, surf, ext, ok))
    n_all = len(cen)
    src_ok = ok[:P]                  # who gets lists
    member_ok = src_ok.copy()        # who is in them
    if grid:
        member_ok[:S] = False

    refl = np.r_[table.specular[g.spheres.texture] > 0.001959 if S else np.zeros(0, bool),
                 table.specular[g.cylinders.texture] > 0.001959 if C else np.zeros(0, bool)]
    # one grid pass for the wider relation (proxy overlaps proxy), both lists filtered from it
    # inner lists cost a grid pass over every primitive (scenes/gen_spheres.py: 0.31 s at
    # 10⁵ spheres, 25.8 s at 10⁶ for a render 0.56 → 0.50 s faster; measured): beyond
    # INNER_MAX_PRIMS the search keeps traversing instead
    inner = P <= INNER_MAX_PRIMS
    try:
        if not inner:
            raise ValueError("too many primitives for inner lists")
        start, index = proxy_neighbours(cen, ext, ext, np.r_[src_ok, np.zeros(n_all - P, bool)])
    except ValueError:
        # too dense for inner lists (the search then keeps traversing); mirror lists only
        inner = False
        try:
            start, index = proxy_neighbours(cen, surf, ext, np.r_[refl & src_ok, np.zeros(n_all - P, bool)])
        except ValueError as e:
            if warn is not None:
                warn(f"mirror rays between overlapping spheres may miss close neighbours: {e}", None)
            return
    start, index = start[:P + 1], index[:start[P]]
    owner = np.repeat(np.arange(P), np.diff(start))
    dist = np.linalg.norm(cen[owner] - cen[index], axis=1)

    def csr(sel):
        """CSR over the P proxied primitives of the pairs ``sel``, drawn members only;
        and which owners have a non-proxied primitive among their pairs."""
        o, i = owner[sel], index[sel]
        dirty = np.zeros(P, bool)
        np.logical_or.at(dirty, o[i >= P], True)
        keep = i < P
        keep[keep] = member_ok[i[keep]]
        o, i = o[keep], i[keep]
        st = np.zeros(P + 1, np.int64)
        np.add.at(st, o + 1, 1)
        ids = np.where(i >= S, (i - S) | CYL_SELF, i).astype(np.uint32)
        return np.cumsum(st), ids, dirty

    # rays leaving A (mirror surfaces only): B's proxy may contain a point of A's surface
    nb_start, nb_ids, _ = csr(refl[owner] & (dist < surf[owner] + ext[index]))
    tables["has_neighbours"] = len(nb_ids) > 0
    # which kinds the lists hold at all: a list loop tests only those (dna's lists hold no
    # cylinder: the cylinder test in each iteration had cost 12 % of its kernel time)
    kinds_of = lambda ids: (bool(np.any((ids & CYL_SELF) == 0)), bool(np.any((ids & CYL_SELF) != 0)))
    tables["list_spheres"], tables["list_cyls"] = kinds_of(nb_ids)
    tables["nb_start"] = be.column(nb_start, np.uint32)
    tables["nb_index"] = be.column(nb_ids if len(nb_ids) else np.zeros(2), np.uint32)
    tables["nb_cyl_base"] = S
    if not inner:
        return
    # inner lists: C's surface may lie inside A's proxy
    in_start, in_ids, dirty = csr(dist < ext[owner] + surf[index])
    stop = member_ok & ~dirty & (np.diff(in_start) <= INNER_MAX)
    # shadow rays leaving an opaque proxied sphere outward may start at the edge of its
    # reach (the integrator tests the inner list over the part skipped): only where every
    # listed neighbour casts shadows (filtering would need each crossing)
    casts = np.r_[table.opacity[g.spheres.texture] >= OPAQUE if S else np.zeros(0, bool),
                  table.opacity[g.cylinders.texture] >= OPAQUE if C else np.zeros(0, bool)]
    own = np.repeat(np.arange(P), np.diff(in_start))
    member = np.where((in_ids & CYL_SELF) != 0, (in_ids & ~np.uint32(CYL_SELF)).astype(np.int64) + S, in_ids)
    weak = np.zeros(P, bool)
    np.logical_or.at(weak, own, ~casts[member])
    opaque_proxied = np.zeros(P, bool)
    opaque_proxied[built.opaque_spheres] = not grid
    jump = stop & opaque_proxied & ~weak
    tables["has_in_jump"] = bool(np.any(jump))
    tables["in_jump"] = be.column(np.r_[jump.astype(np.uint32), 0, 0], np.uint32)
    # a mirror ray that jumps to the edge of A's reach may start there inside the proxy of
    # a B whose surface lies farther on; a search that then stops on another sphere X
    # (in_stop) would miss B where B's surface comes before X's proxy. So the closest-hit
    # jump tests A's whole proxy-overlap list (every B whose proxy reaches A's), nearest
    # root anywhere on the ray, and is allowed where that list is at most INNER_MAX long
    jl_start, jl_ids, jl_dirty = csr(np.ones(len(owner), bool))
    jump_ch = jump & ~jl_dirty & (np.diff(jl_start) <= INNER_MAX)
    tables["has_jl_jump"] = bool(np.any(jump_ch))
    tables["jl_jump"] = be.column(np.r_[jump_ch.astype(np.uint32), 0, 0], np.uint32)
    tables["jl_start"] = be.column(jl_start, np.uint32)
    tables["jl_index"] = be.column(jl_ids if len(jl_ids) else np.zeros(2), np.uint32)
    tables["sphere_reach"] = be.column(np.r_[reach, 0, 0], np.float32)
    tables["has_in_stop"] = bool(np.any(stop))
    tables["has_inner"] = len(in_ids) > 0
    tables["in_start"] = be.column(in_start, np.uint32)
    tables["in_index"] = be.column(in_ids if len(in_ids) else np.zeros(2), np.uint32)
    tables["in_stop"] = be.column(np.r_[stop.astype(np.uint32), 0, 0], np.uint32)
    for ids in (in_ids, jl_ids):
        sph, cyl = kinds_of(ids)
        tables["list_spheres"] |= sph
        tables["list_cyls"] |= cyl


def _analytic(scene: model.Scene, origin):
    from ..plugins.engine.common import InfCylSpec, PlaneSpec
    g = scene.geometry
    planes, icyls = [], []
    for i in range(len(g.planes)):
        n = np.asarray(g.planes.normal[i], np.float64)
        ln = np.linalg.norm(n)
        if ln == 0:
            continue
        n = n / ln
        c = g.planes.center[i] - origin
        planes.append(PlaneSpec(n, float(n @ c), int(g.planes.texture[i]), int(g.planes.clip[i])))
    ic = g.infinite_cylinders
    for i in range(len(ic)):
        a = np.asarray(ic.axis[i], np.float64)
        ln = np.linalg.norm(a)
        if ln == 0 or ic.radius[i] <= 0:
            continue
        icyls.append(InfCylSpec(ic.center[i] - origin, a / ln, float(ic.radius[i]),
                                int(ic.texture[i]), int(ic.clip[i])))
    return planes, icyls


def _volumes(scene: model.Scene, origin, warn):
    if not scene.geometry.volumes:
        return []
    from ..plugins.tachyon_volume import build_marches
    from ..volumes import load_volumes
    return build_marches(load_volumes(scene, warn), origin)


def _scapes(scene: model.Scene):
    if not scene.geometry.scapes:
        return []
    from .. import scape as scape_mod
    out = []
    for s in scene.geometry.scapes:
        V, N, F = scape_mod.scape_mesh(s)
        if len(F) == 0:
            continue
        out.append((V[F], N[F], s.texture, s.clip))
    return out


# More mesh triangles than this per camera sample (W·H·spp): build the BVH fast (Embree's
# robust mode, no spatial splits) rather than well. HIGH quality costs ~1.5–2 µs per
# triangle here, robust ~0.3 µs; robust traversal costs 35–60 % more on the examples
# (camera rays into dna's and 820spheres' proxies, measured), about nothing more on 10⁶
# random spheres. The examples have at most ~0.6 triangles per sample.
FAST_BVH_TRIANGLES_PER_SAMPLE = 4


BVH_MODES = {"auto": None, "high": False, "fast": True}


def _mi_mesh(name: str, positions: np.ndarray, faces: np.ndarray):
    """A Mitsuba triangle mesh (no normals, no BSDF yet) from (V, 3) positions and (F, 3)
    faces, under JIT and scalar variants alike."""
    import drjit as dr
    import mitsuba as mi
    from ..plugins import backend as be
    m = mi.Mesh(name, vertex_count=len(positions), face_count=len(faces),
                has_vertex_normals=False, props=mi.Properties())
    Fv, Uv = (dr.scalar.ArrayXf, dr.scalar.ArrayXu) if be.scalar() else (mi.Float, mi.UInt32)
    mp = mi.traverse(m)
    mp["vertex_positions"] = Fv(np.ascontiguousarray(positions, np.float32).ravel())
    mp["faces"] = Uv(np.ascontiguousarray(faces, np.uint32).ravel())
    mp.update()
    return m


def _attach_shadow_core(integrator, g, built, table, samples: int) -> None:
    """Give the integrator the shadow core (:mod:`.shadow_core`) as its own Embree scene,
    built fast (Embree's robust mode), where the scene has one. (With octahedra for the
    spheres, lattice's 36,936 faces built in 6 ms this way and in 29 ms at high quality, whose
    render was 4 % faster: less than the build costs a command-line render.)"""
    import mitsuba as mi
    from .shadow_core import build_core
    lights = [l.position for l in integrator.lights if l.kind == "point"]
    core = build_core(g, built, np.asarray(table.opacity, np.float64), lights, samples)
    if core is None:
        return
    scene = {"type": "scene", "core": _mi_mesh("tachyon_shadow_core", core.positions, core.faces)}
    if mi.variant().startswith("llvm"):
        scene["embree_use_robust_intersections"] = True      # (an Embree setting: CPU only)
    integrator.set_core(core, mi.load_dict(scene))


SPHERE_MODES = {"auto": None, "grid": True, "proxies": False}


def sphere_grid_of(mode: str) -> Optional[bool]:
    """``compile_scene``'s ``sphere_grid`` for a mode name (auto, grid, proxies)."""
    if mode not in SPHERE_MODES:
        raise SceneError(f"unknown sphere mode {mode!r} (expected auto, grid or proxies)")
    return SPHERE_MODES[mode]


def fast_bvh_of(mode: str) -> Optional[bool]:
    """``compile_scene``'s ``fast_bvh`` for a mode name (auto, high, fast)."""
    if mode not in BVH_MODES:
        raise SceneError(f"unknown BVH mode {mode!r} (expected auto, high or fast)")
    return BVH_MODES[mode]


def compile_scene(scene: model.Scene, *, spp: Optional[int] = None, warn=None,
                  weight_cutoff: float = 0.05 / 255, fast_bvh: Optional[bool] = None,
                  sphere_grid: Optional[bool] = None) -> Compiled:
    import drjit as dr
    import mitsuba as mi
    from ..plugins.tachyon_bsdf import TachyonBSDF
    from ..plugins.tachyon_camera import camera_frame
    from ..plugins.tachyon_integrator import TachyonIntegrator
    from ..plugins import backend as be

    if warn is not None and not callable(warn):
        warn = warn.warn                    # a WarningSink

    W, H = scene.resolution
    cam = scene.camera
    frame = camera_frame(cam, W, H)
    table = build_table(scene.textures)
    bsdf = TachyonBSDF(mi.Properties())
    bsdf.set_table(dict(ambient=table.ambient, diffuse=table.diffuse, specular=table.specular,
                        opacity=table.opacity, phong=table.phong, phong_size=table.phong_size,
                        metal=table.metal, r3d=table.r3d, outline=table.outline,
                        outline_width=table.outline_width, color=table.color))
    bsdf.texfuncs = _texfunc_evaluators(table, scene, warn)

    ortho = cam.projection == "orthographic"
    px_world = frame.py / H
    # spheres are found through a grid instead of Embree's BVH of proxies (compile/
    # sphere_grid.py; everything else stays in the mesh), on the CPU only: OptiX traverses
    # the proxies in hardware (``sphere_grid``: None or True, wherever there are spheres;
    # False never)
    from . import sphere_grid as SG
    use_grid = (sphere_grid is not False and mi.variant().startswith("llvm")
                and SG.eligible(scene) is None)
    built = build_geometry(scene, table.opacity, px_world, ortho, extra_triangles=_scapes(scene),
                           sphere_grid=use_grid)
    grid = None
    if use_grid:
        grid = SG.build(built.sphere_center, built.sphere_radius,
                        np.r_[built.opaque_spheres, built.single_spheres].astype(np.int64))
        if grid is None:             # too fine for float32 where it lies: proxies after all
            use_grid = False
            built = build_geometry(scene, table.opacity, px_world, ortho,
                                   extra_triangles=_scapes(scene))
    built.stats["spheres"] = "grid" if use_grid else "proxies"
    origin = built.origin

    # ---------------------------------------------------------------- shapes
    shapes = {"type": "scene"}
    nspp = int(spp) if spp else int(cam.antialiasing) + 1
    n_tris = len(built.mesh.faces) if built.mesh is not None else 0
    if fast_bvh is None:
        fast_bvh = n_tris > FAST_BVH_TRIANGLES_PER_SAMPLE * W * H * nspp
    built.stats["bvh"] = "fast" if fast_bvh else "high"
    if fast_bvh and mi.variant().startswith("llvm"):
        # Embree's robust mode builds without spatial splits: 10⁶ spheres (8 M triangles)
        # 15 → 2.7 s of build, the same image, tracing within noise there; on the examples'
        # dense small scenes tracing is 35–60 % slower, so only where the build dominates
        # (an Embree setting: OptiX builds its own way)
        shapes["embree_use_robust_intersections"] = True
    parts = []          # (shape id, kind array, tex, clip, aux)
    sph_tex = scene.geometry.spheres.texture
    sph_clip = scene.geometry.spheres.clip
    singles = np.asarray(built.single_spheres if not use_grid else [], np.int64)
    for j, (i, c, r) in enumerate(zip(singles.tolist(), built.sphere_center[singles].tolist(),
                                      built.sphere_radius[singles].tolist())):
        key = f"sphere_{j}"
        shapes[key] = {"type": "sphere", "center": c, "radius": r, "bsdf": bsdf}
        parts.append((key, K_SPHERE, [sph_tex[i]], [sph_clip[i]], [i]))
    # lights' RAD spheres are not Mitsuba shapes: the integrator tests them analytically
    light_colors = [scene.lights[li].color for (_, _, li) in built.light_spheres]
    mesh = built.mesh
    if mesh is not None:
        m = _mi_mesh("tachyon_mesh", mesh.positions, mesh.faces)
        # Mitsuba holds them now; what else needs the mesh keeps other_tris
        mesh.positions = mesh.faces = None
        m.set_bsdf(bsdf)
        shapes["mesh"] = m
        parts.append(("mesh", mesh.kind, mesh.tex, mesh.clip, mesh.aux))
    shapes["sensor"] = {"type": "perspective", "fov": 2 * math.degrees(math.atan(0.5 / cam.zoom)),
                        "fov_axis": "y",
                        "film": {"type": "hdrfilm", "width": W, "height": H, "pixel_format": "rgb",
                                 "rfilter": {"type": "box"}}}
    if be.scalar():
        # Mitsuba warns that Python integrators are slow in scalar modes: asked for, known
        logger = mi.Thread.thread().logger()
        level = logger.log_level()
        logger.set_log_level(mi.LogLevel.Error)
        try:
            integrator = TachyonIntegrator(mi.Properties())
        finally:
            logger.set_log_level(level)
    else:
        integrator = TachyonIntegrator(mi.Properties())
    integrator.weight_cutoff = weight_cutoff
    shapes["integrator"] = integrator
    mscene = mi.load_dict(shapes)

    # ---------------------------------------------------------------- tables
    from .geometry import PrimTable
    prim = PrimTable()
    by_id = {s.id(): s for s in mscene.shapes()}
    bases = {}
    for key, kind, tex, clip, aux in parts:
        bases[key] = prim.add(kind, tex, clip, aux)
    max_id = 0
    ids = {}
    # scalar variants find a shape's base by name (backend.shape_base), not by pointer id
    for key in (() if be.scalar() else bases):
        sh = by_id[key]
        sid = int(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(sh))[0])
        ids[key] = sid
        max_id = max(max_id, sid)
    shape_base = np.zeros(max_id + 1, np.uint32)
    for key, sid in ids.items():
        shape_base[sid] = bases[key]
    kind_col, tex_col, clip_col, aux_col = prim.columns()

    # (be.column pads one-entry columns: see there)
    F = lambda a: be.column(a, np.float32)
    # 3-vectors are stored interleaved (x y z x y z ...): dr.gather(mi.Point3f, table, i)
    P3 = lambda a: F(a) if len(a) else F(np.zeros(3))
    V3 = P3
    U = lambda a: be.column(a, np.uint32)
    I32 = lambda a: be.column(a, np.int32)
    F64 = lambda a: be.column(a, np.float64)
    g0 = scene.geometry
    tables = {
        "shape_base": U(shape_base), "kind": U(kind_col), "tex": U(tex_col),
        "clip": I32((clip_col.astype(np.int32))), "aux": U(aux_col),
        "slot": U(table.slot),
        "has_spheres": len(built.sphere_center) > 0,
        # centre and radius side by side (x y z r ...): one 16-byte read per sphere test,
        # which Dr.Jit makes a packet load (AMD EPYC, AVX2: 32 cycles a packet against
        # 123–129 for four masked gathers; docs/render-phase.md)
        "sphere_cr": F(np.c_[built.sphere_center, built.sphere_radius].ravel()
                       if len(built.sphere_center) else np.zeros(4)),
        # the same in double, re-centred from the float64 model (see TachyonIntegrator.refine_t)
        "sphere_center64": F64(((scene.geometry.spheres.center - origin).ravel()
                                           if len(scene.geometry.spheres) else np.zeros(3))),
        "sphere_radius64": F64((scene.geometry.spheres.radius.astype(np.float64)
                                           if len(scene.geometry.spheres) else np.zeros(1))),
        "has_tris": len(built.tri_ng) > 0,
        "tri_ng": V3(built.tri_ng), "tri_n": V3(built.tri_n.reshape(-1, 3)),
        "tri_c": P3(built.tri_c.reshape(-1, 3)),
        "has_vcstri": bool(np.any(scene.geometry.triangles.kind == model.VCSTRI)),
        "has_cyls": len(built.cyl_base) > 0,
        "cyl_base": P3(built.cyl_base), "cyl_axis": V3(built.cyl_axis),
        "cyl_len": F(built.cyl_len if len(built.cyl_len) else [0.0]),
        "cyl_rad": F(built.cyl_rad if len(built.cyl_rad) else [0.0]),
        "has_boxes": len(built.box_center) > 0, "box_center": P3(built.box_center),
        # boxes in double (exact slab distances: Tachyon's normal rule ties along diagonals)
        "box_min64": F64(((np.minimum(g0.boxes.min, g0.boxes.max) - origin).ravel()
                                     if len(g0.boxes) else np.zeros(3))),
        "box_max64": F64(((np.maximum(g0.boxes.min, g0.boxes.max) - origin).ravel()
                                     if len(g0.boxes) else np.zeros(3))),
        "has_rings": len(built.ring_center) > 0,
        "ring_center": P3(built.ring_center), "ring_normal": V3(built.ring_normal),
        "ring_inner": F(built.ring_inner if len(built.ring_inner) else [0.0]),
        "ring_outer": F(built.ring_outer if len(built.ring_outer) else [0.0]),
        "light_sphere_color": P3(np.asarray(light_colors, np.float64).reshape(-1, 3)),
        "has_outline": bool(np.any(table.outline > 0)),
        "has_r3d": bool(np.any(table.r3d > 0)),
    }
    # shadow transmission of dropped transparent copies, per primitive (geometry._dedupe)
    extra = None
    for kinds, col in (((K_SPHERE,), built.sphere_shadow), ((K_TRI, K_STRI, K_VCSTRI), built.tri_shadow)):
        if len(col) and np.any(col < 1):
            m = np.isin(kind_col, kinds)
            extra = np.ones(len(kind_col)) if extra is None else extra
            extra[m] = col[aux_col[m]]
    if extra is not None and np.any(extra < 1):
        tables["has_dup_filter"] = True
        tables["dup_filter"] = F(extra)
    g = scene.geometry
    # neighbour lists over the proxied primitives: spheres, then cylinders
    C = len(built.cyl_base)
    if grid is not None:
        # each cell's list as the pair (first, end) of grid_index, side by side: the walk
        # reads both in one branch-free packet load (backend.gather_pair)
        tables["grid_range"] = U(np.stack([grid.start[:-1], grid.start[1:]], 1).ravel())
        tables["grid_index"] = U(grid.index if len(grid.index) else [0])
        tables["grid_outliers"] = U(grid.outliers if len(grid.outliers) else [0])
        tables["grid_geometry"] = dict(lo=grid.lo, hi=grid.lo + grid.cell * grid.dims, cell=grid.cell,
                                       dims=grid.dims, outliers=len(grid.outliers),
                                       entries=len(grid.index),
                                       alone=built.mesh is None,
                                       textures=np.unique(g.spheres.texture).astype(np.int64))
        if np.any(built.sphere_shadow < 1):
            tables["has_sphere_filter"] = True
            tables["sphere_filter"] = F(built.sphere_shadow)
        built.stats["grid_cells"] = int(np.prod(grid.dims))
        built.stats["grid_entries"] = int(len(grid.index))
        if C > 0:
            _neighbour_tables(tables, g, built, table, warn, grid=True)
    elif len(built.opaque_spheres) + C > 0:
        _neighbour_tables(tables, g, built, table, warn)
    tables["cyl_tex"] = U(g.cylinders.texture if C else [0])
    tables["cyl_clip"] = I32((g.cylinders.clip.astype(np.int32) if C else np.array([-1], np.int32)))
    tables["sphere_tex"] = U(g.spheres.texture if len(g.spheres) else [0])
    tables["sphere_clip"] = I32((g.spheres.clip.astype(np.int32) if len(g.spheres) else np.array([-1], np.int32)))
    bsdf.prim_tex = tables["tex"]              # (the same column: no second copy)
    bsdf.shape_base = be.column(shape_base, np.uint32)
    tables["shape_base_by_name"] = bases
    bsdf.shape_base_by_name = bases

    planes, icyls = _analytic(scene, origin)
    clip_planes = []
    for cg in scene.clip_groups:
        pl = np.asarray(cg.planes, np.float64).reshape(-1, 4)
        loc = [(float(a), float(b), float(c), float(d - (a * origin[0] + b * origin[1] + c * origin[2])))
               for a, b, c, d in pl]
        clip_planes.append(loc)
    volumes = _volumes(scene, origin, warn)
    integrator.setup(bsdf=bsdf, cam=frame, raydepth=cam.raydepth, spp=nspp, settings=scene.settings,
                     lights=_lights(scene, origin), planes=planes, icyls=icyls, clip_planes=clip_planes,
                     origin=origin, tables=tables, light_spheres=built.light_spheres,
                     volumes=volumes)
    if not be.scalar():
        _attach_shadow_core(integrator, g, built, table, W * H * nspp)
    # pixels no bounded surface can reach are background: not traced (JIT variants)
    from .coverage import pixel_mask
    integrator.pixel_mask = None if be.scalar() else pixel_mask(frame, built, scene, origin,
                                                                len(planes) + len(icyls))
    if scene.settings.ao is not None:
        from ..plugins.tachyon_ao import AmbientOcclusionTerm
        integrator.ao = AmbientOcclusionTerm(scene.settings.ao)
    nprims = int(kind_col.size if prim.count else 0) + len(planes) + len(icyls)
    return Compiled(scene=mscene, integrator=integrator, bsdf=bsdf, table=table, width=W, height=H,
                    spp=nspp, shapes=len(parts), primitives=nprims, origin=origin, info=built.stats)
