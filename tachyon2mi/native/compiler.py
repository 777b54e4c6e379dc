"""Scene model -> a Mitsuba scene description (the native engine's compiler).

:func:`build` returns a :class:`Built`: the scene dict in an abstract form (BSDFs as
``{"type": "ref", "id": "bsdf_<k>"}``, meshes as ``mi.Mesh`` objects beside it) and
what the parameter keys need to know. :meth:`Built.load_dict` makes the dict that
``mi.load_dict`` takes in this process (BSDF objects shared by reference);
:mod:`tachyon2mi.native.export` writes the same scene as XML + PLY files.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import numpy as np

from .. import model
from . import bonds as bondmod, camera as cammod, clipping, lights as lightmod, materials as matmod, shapes as shapemod
from . import transparency

MATERIALS = ("physical", "tachyon")
LIGHTS = ("physical", "tachyon")
BACKGROUNDS = ("auto", "ambient", "emitter", "film")
SENSORS = cammod.SENSORS


@dataclass(frozen=True)
class NativeOptions:
    """How the native scene is built (``to_mitsuba(..., **options)``).

    ``materials``: physical (built-in BSDFs, :mod:`.materials`) or tachyon (the registered
    ``tachyon_look`` BSDF). ``lights``: physical (built-in emitters, 1/d²) or tachyon
    (registered falloff-free ones). ``gradients``: build for visibility-aware gradients
    (small area lights, film background; :mod:`.lights`). ``background``: auto (film
    with ``gradients``, else ambient), ambient (a white sky for Tachyon's ambient term,
    BACKGROUND behind), emitter or film (:func:`.lights.environment`). ``spp``: sampler count (default
    ANTIALIASING + 1, at least 16). ``fog``: medium (a homogeneous medium around the
    camera, volpath) or off. ``sensor``: builtin (Mitsuba's own sensors, the nearest one
    with a warning where none is exact) or tachyon (the registered ``tachyon_camera``
    where no built-in is exact: FISHEYE, non-square pixels, PERSPECTIVE_DOF's lens;
    :mod:`.sensors`). ``sampler``: the sensor's Mitsuba sampler (:data:`.camera.SAMPLERS`;
    ``ldsampler`` halves the seed-to-seed spread of gradient renders, docs/native_gradients.md).
    """
    materials: str = "physical"
    lights: str = "physical"
    gradients: bool = False
    background: str = "auto"
    spp: Optional[int] = None
    fog: str = "medium"
    sensor: str = "builtin"
    #: auto | curve | builtin: many opaque spheres as ``linearcurve`` spheres in a world
    #: scaled by ``world_scale`` (default: chosen, :mod:`.sphere_groups`)
    sphere_shapes: str = "auto"
    world_scale: Optional[float] = None
    sampler: str = "independent"

    def check(self):
        from ..errors import SceneError
        from .sphere_groups import SPHERE_SHAPES, check_power_of_two
        for name, allowed in (("materials", MATERIALS), ("lights", LIGHTS), ("background", BACKGROUNDS),
                              ("fog", ("medium", "off")), ("sensor", SENSORS),
                              ("sphere_shapes", SPHERE_SHAPES), ("sampler", cammod.SAMPLERS)):
            v = getattr(self, name)
            if v not in allowed:
                raise SceneError(f"native engine: {name}={v!r} is not one of {', '.join(allowed)}")
        if self.world_scale is not None:
            check_power_of_two(self.world_scale)
        return self


@dataclass
class Built:
    scene: model.Scene
    options: NativeOptions
    shapes: Dict[str, dict]                 # dict shapes (BSDFs as refs)
    meshes: Dict[str, tuple]                # key -> (mi.Mesh, bsdf ref)
    bsdfs: Dict[str, dict]                  # id -> BSDF dict
    emitters: Dict[str, dict]
    sensor: dict
    medium: Optional[dict]
    film_background: Optional[np.ndarray]   # composited behind alpha after rendering
    sphere_keys: Dict[int, str] = field(default_factory=dict)
    cylinder_keys: Dict[int, str] = field(default_factory=dict)
    # bond curves (:mod:`.bonds`): key -> (cylinder indices, bsdf ref); cylinder i -> (key, segment)
    bond_curves: Dict[str, tuple] = field(default_factory=dict)
    bond_segments: Dict[int, Tuple[str, int]] = field(default_factory=dict)
    mesh_info: List[shapemod.MeshInfo] = field(default_factory=list)
    light_info: List[lightmod.LightInfo] = field(default_factory=list)
    plugins: Tuple[str, ...] = ()           # registered (non built-in) plugins the scene names
    texture_bsdf: Dict[int, str] = field(default_factory=dict)   # texture index -> BSDF id
    objects: Dict[str, object] = field(default_factory=dict)     # BSDF id -> object (load_dict)
    nearest: Dict[str, dict] = field(default_factory=dict)       # registered entry -> nearest built-in
    # many-sphere curves (:mod:`.sphere_groups`): the world is ``world_scale`` times the model's
    world_scale: float = 1.0
    curves: List[object] = field(default_factory=list)           # sphere_groups.CurveGroup
    sphere_curve: Optional[np.ndarray] = None                    # (N,) curve number or -1
    sphere_segment: Optional[np.ndarray] = None                  # (N,) segment in that curve
    curve_objects: Dict[str, object] = field(default_factory=dict)   # curve key -> mi.Shape (load_dict)
    curve_bsdfs: Dict[str, dict] = field(default_factory=dict)       # their colour-free BSDFs
    curve_colors: Dict[str, object] = field(default_factory=dict)    # BSDF id -> colour texture (load_dict)
    width: int = 0
    height: int = 0
    spp: int = 16

    def nearest_builtin(self, key: str) -> dict:
        """The built-in plugin that replaces a registered one (export for Mitsuba's CLI)."""
        return self.nearest[key]

    @property
    def transparent(self) -> bool:
        """A surface lets light through (a ``mask``: OPACITY < 1 or a clip group; a
        transparent ``tachyon_look``): shadow rays must pass it, which ``volpath`` does."""
        return any(transparency.lets_light_through(d) for d in self.bsdfs.values())

    @property
    def needs_medium(self) -> bool:
        return self.medium is not None or any(
            "interior" in d for d in self.shapes.values() if isinstance(d, dict))

    def default_integrator(self, gradients: bool = False) -> dict:
        """``prb_projective`` when gradients of positions are asked for (docs/native.md,
        gradients table); ``volpath`` where a medium needs it or a surface is transparent
        (its next-event rays pass through ``mask`` surfaces, as Tachyon's shadows are
        filtered by transparent objects; ``path``'s are blocked, and light then reaches
        what lies behind only through caustic paths: fireflies); ``path`` otherwise."""
        if gradients:
            d = {"type": "prb_projective", "max_depth": max(2, min(self.scene.camera.raydepth, 8))}
        else:
            d = {"type": "volpath" if self.needs_medium or self.transparent else "path",
                 "max_depth": max(2, self.scene.camera.raydepth + 1)}
        return self.with_film_background(d)

    def integrator_for(self, integrator=None):
        """The integrator a render of this scene uses: the caller's (:meth:`with_film_background`)
        or, for None, :meth:`default_integrator`."""
        if integrator is None:
            return self.default_integrator(self.options.gradients)
        return self.with_film_background(integrator)

    def with_film_background(self, integrator):
        """An integrator dict, with ``hide_emitters`` where the environment lights the scene
        but camera rays must show the film background (docs/native.md, Ambient), unless the
        dict sets it; integrator objects are left as they are."""
        from .render import HIDES_EMITTERS
        if (isinstance(integrator, dict) and integrator.get("type") in HIDES_EMITTERS
                and "hide_emitters" not in integrator and self.film_background is not None
                and "environment" in self.emitters):
            return {**integrator, "hide_emitters": True}
        return integrator

    def abstract_dict(self, integrator: Optional[dict] = None) -> dict:
        """The scene dict with BSDFs as top-level entries referenced by id (export form;
        meshes still as objects)."""
        d = {"type": "scene", "integrator": self.integrator_for(integrator or None), "sensor": self.sensor}
        d.update(self.bsdfs)
        d.update(self.emitters)
        d.update(self.shapes)
        for k, (m, ref) in self.meshes.items():
            d[k] = (m, ref)
        for k, (idx, ref) in self.bond_curves.items():
            d[k] = ("curve", idx, ref)
        return d

    def load_dict(self, integrator=None) -> dict:
        """The dict for ``mi.load_dict`` in this process: every BSDF instantiated once and
        shared by the shapes that use it, meshes with their BSDF set."""
        import mitsuba as mi
        from .spheres import segment_colors
        from .sphere_groups import with_colors
        self.curve_colors = {g.bsdf_id: segment_colors(g.colors) for g in self.curves if g.colors is not None}
        objs = {k: mi.load_dict(with_colors(v, self.curve_colors[k]) if k in self.curve_colors else v)
                for k, v in self.bsdfs.items()}
        self.objects = objs

        def resolve(v):
            if isinstance(v, dict):
                if v.get("type") == "ref" and v.get("id") in objs:
                    return objs[v["id"]]
                return {k: resolve(x) for k, x in v.items()}
            return v
        d = {"type": "scene", "sensor": self.sensor, "integrator": self.integrator_for(integrator)}
        d.update(self.emitters)
        for k, v in self.shapes.items():
            d[k] = resolve(v)
        for k, (m, ref) in self.meshes.items():
            m.set_bsdf(objs[ref["id"]])
            d[k] = m
        from .spheres import curve_shape
        self.curve_objects = {g.key: curve_shape(g.centers, g.radii, objs[g.bsdf_id], name=g.key)
                              for g in self.curves}
        d.update(self.curve_objects)
        c = self.scene.geometry.cylinders
        for k, (idx, ref) in self.bond_curves.items():
            d[k] = bondmod.curve_shape(c.base[idx], c.apex[idx], c.radius[idx], objs[ref["id"]])
        return d


def _spheres(scene: model.Scene, bsdf_ref, variant: str, built: Built, curve: np.ndarray) -> Dict[str, dict]:
    """Built-in ``sphere`` shapes (keys ``sphere_<i>``) for the spheres not in ``curve``;
    one :class:`.sphere_groups.CurveGroup` per BSDF for those in it (``built.curves``)."""
    from .builtin_spheres import sphere_shapes
    from .sphere_groups import curve_groups
    s = scene.geometry.spheres
    out: Dict[str, dict] = {}
    if not len(s):
        return out
    ok = s.radius > 0
    tex = s.texture.astype(np.int64)
    n = len(s)
    built.sphere_curve = np.full(n, -1, np.int32)
    built.sphere_segment = np.full(n, -1, np.int64)
    by_texture: Dict[int, np.ndarray] = {}
    for t in np.unique(tex[ok]):
        mask = ok & (tex == t)
        sel = np.nonzero(mask & ~curve)[0]
        if len(sel):
            ref = bsdf_ref(int(t))
            tag = ref.pop("_tex", None)
            keys = [f"sphere_{i}" for i in sel]
            out.update(sphere_shapes(s.center[sel].astype(np.float32), s.radius[sel].astype(np.float32),
                                     None, bsdf=ref, variant=variant, keys=keys))
            if self_lit(scene.textures[int(t)]):
                # each sphere its own tagged reference: _self_lit gives it the area emitter
                for key in keys:
                    out[key]["bsdf"] = dict(ref, _tex=tag)
            built.sphere_keys.update({int(i): f"sphere_{i}" for i in sel})
        csel = np.nonzero(mask & curve)[0]
        if len(csel):
            by_texture[int(t)] = csel
    built.curves, extra = curve_groups(scene, by_texture, bsdf_ref, built.options.materials)
    built.curve_bsdfs = extra
    for g, grp in enumerate(built.curves):
        built.sphere_curve[grp.index] = g
        built.sphere_segment[grp.index] = np.arange(len(grp.index))
    return out


def self_lit(tex: model.Texture) -> bool:
    """A texture that shows only its ambient term (DIFFUSE, SPECULAR and PHONG 0, AMBIENT > 0),
    such as Sage's background plane, is a light source in a physical scene."""
    return tex.ambient > 0 and tex.diffuse <= 0 and tex.specular <= 0 and tex.phong <= 0


def _self_lit(scene: model.Scene, shapes: Dict[str, dict], meshes: Dict[str, tuple]) -> None:
    """Strip the texture tags from the BSDF references; self-lit textures give their
    shapes an ``area`` emitter of radiance AMBIENT × C (meshes keep only the BSDF)."""
    from .texbake import texture_boxes
    boxes = texture_boxes(scene)
    for k, v in shapes.items():
        b = v.get("bsdf") if isinstance(v, dict) else None
        if not isinstance(b, dict) or "_tex" not in b:
            continue
        t = b.pop("_tex")
        tex = scene.textures[t]
        if self_lit(tex):
            v["emitter"] = {"type": "area", "radiance": matmod.emission(tex, scene.images, boxes.get(t))}
    for k, (m, ref) in meshes.items():
        ref.pop("_tex", None)


def _fog(scene: model.Scene, opts: NativeOptions, warn) -> Optional[dict]:
    """FOG as a homogeneous scattering medium around the camera (the nearest physical
    equivalent of Tachyon's blend toward the fog colour, spec §6.7): σ_t = DENSITY for
    EXP/EXP2, ln 2 / ((START+END)/2) for LINEAR (half the light survives half-way),
    albedo = the fog colour. Tachyon's fog is not lit; this one is lit by the lights."""
    f = scene.settings.fog
    if f.mode == "off" or opts.fog == "off":
        return None
    if f.mode == "linear":
        mid = max((f.start + f.end) / 2, 1e-6)
        sigma = float(np.log(2.0) / mid)
    else:
        sigma = float(max(f.density, 0.0))
    if warn is not None:
        warn(f"native engine: {f.mode.upper()} FOG is drawn as a homogeneous medium "
             f"(sigma_t {sigma:g}, albedo the fog colour; rendered with volpath)", f.loc)
    return {"type": "homogeneous", "sigma_t": sigma,
            "albedo": {"type": "rgb", "value": [float(x) for x in np.clip(f.color, 0, 1)]}}


def _volumes(scene: model.Scene, warn) -> Dict[str, dict]:
    if not scene.geometry.volumes:
        return {}
    from ..plugins.tachyon_volume import box_shape_dict, medium_dict
    from ..volumes import load_volumes
    from .volume_clip import clip_medium
    out = {}
    for i, v in enumerate(load_volumes(scene, warn)):
        med = medium_dict(v, None, albedo="heat")
        if 0 <= v.clip < len(scene.clip_groups):      # spec §3.8: cut into the σ_t grid
            med = clip_medium(med, v, np.asarray(scene.clip_groups[v.clip].planes, np.float64).reshape(-1, 4))
        out[f"scalarvol_{i}"] = box_shape_dict(v, None, med)
    return out


def build(scene: model.Scene, options: NativeOptions = NativeOptions(), warn=None) -> Built:
    """Compile ``scene`` for the native engine. Needs a Mitsuba variant set."""
    import mitsuba as mi
    from . import sphere_groups, world_scale
    options.check()
    user = scene
    k = sphere_groups.scale_for(user, options.sphere_shapes, options.gradients, options.materials,
                                options.world_scale)
    scene = world_scale.scaled_scene(user, k or 1.0)
    W, H = scene.resolution
    spp = options.spp or max(16, scene.camera.antialiasing + 1)
    plugins = []
    scene = clipping.split_textures(scene)      # one texture per (texture, clip group)
    if options.materials == "tachyon":
        from . import plugins as plug
        plug.register()
        make = lambda t, index=None: plug.tachyon_look_dict(t, settings=scene.settings)
        make_vc = lambda t, index=None: plug.tachyon_look_vertex_dict(t, settings=scene.settings)
        plugins.append(plug.BSDF_NAME)
    else:
        from .texbake import texture_boxes
        make, make_vc = matmod.physical_maker(scene.images, texture_boxes(scene), warn), matmod.vertex_colour_bsdf
    if scene.clip_groups and clipping.is_clipped(scene):
        clipping.register()
        make, make_vc = clipping.wrap_maker(make), clipping.wrap_maker(make_vc)
        plugins.append(clipping.TEXTURE_NAME)
    table = matmod.BSDFTable(make)
    colour_table = matmod.BSDFTable(make_vc, prefix="bsdf_vc")
    bsdf_ref = lambda t: dict(table.ref(scene.textures, t, warn), _tex=int(t))
    vc_ref = lambda t: colour_table.ref(scene.textures, t, warn)
    if options.lights == "tachyon" and not options.gradients:
        from . import plugins as plug
        plug.register()
        plugins += [n for n in plug.EMITTER_NAMES
                    if any(isinstance(l, k) for l in scene.lights for k in plug.EMITTER_KINDS[n])]
    bg_mode = options.background
    if bg_mode == "auto":
        bg_mode = "film" if options.gradients else "ambient"
    emit, linfo = lightmod.emitters(scene, options.lights, options.gradients)
    env, film_bg = lightmod.environment(scene, bg_mode)
    emit.update(env)
    sensor = world_scale.scale_sensor(cammod.sensor_dict(scene, W, H, spp, warn, options.sensor,
                                                                 sampler=options.sampler), k or 1.0)
    # shapes that move may enter the view from outside it (Mitsuba's projective integrators)
    sensor["film"]["sample_border"] = bool(options.gradients)
    medium = _fog(scene, options, warn)
    if medium is not None:
        sensor["medium"] = medium
    sensor_nearest = None
    if sensor["type"] == "tachyon_camera":
        from . import sensors as sensmod
        plugins.append(sensmod.SENSOR_NAME)
        nearest = world_scale.scale_sensor(cammod.builtin_dict(scene, W, H), k or 1.0)
        sensor_nearest = {**nearest, **{n: sensor[n] for n in ("film", "sampler", "medium") if n in sensor}}
    built = Built(scene, options, {}, {}, {}, emit, sensor, medium, film_bg, width=W, height=H, spp=spp,
                  world_scale=k or 1.0)
    shapes: Dict[str, dict] = {}
    curve = (sphere_groups.curve_selection(scene, sphere_groups.eligible(scene)) if k is not None
             else np.zeros(len(scene.geometry.spheres), bool))
    shapes.update(_spheres(scene, bsdf_ref, mi.variant(), built, curve))
    # cylinders whose ends are hidden (VMD's bonds) as one curve per texture (exact and fast,
    # docs/native-sensors.md); built-in cylinders where gradients of positions are wanted
    # (curve control points are not differentiable in Mitsuba 3.9)
    for bc in ([] if options.gradients else bondmod.plan(scene)):
        if self_lit(scene.textures[bc.texture]):
            continue                 # its shapes need an area emitter: dict cylinders
        ref = bsdf_ref(bc.texture)
        ref.pop("_tex", None)
        key = f"bonds_t{bc.texture}"
        built.bond_curves[key] = (bc.index, ref)
        built.bond_segments.update({int(i): (key, j) for j, i in enumerate(bc.index)})
    shapes.update(shapemod.cylinders(scene, bsdf_ref, skip=built.bond_segments))
    c = scene.geometry.cylinders
    built.cylinder_keys = {i: f"cylinder_{i}" for i in range(len(c)) if f"cylinder_{i}" in shapes}
    shapes.update(shapemod.planes(scene, bsdf_ref))
    for k, v in shapemod.rings_and_boxes(scene, bsdf_ref).items():
        if isinstance(v, tuple):
            built.meshes[k] = v
        else:
            shapes[k] = v
    # SCAPE heights do not follow its X/Z scale: built unscaled, then scaled
    meshes, minfo = shapemod.meshes(world_scale.with_scapes_of(scene, user), bsdf_ref, vc_ref)
    world_scale.scale_meshes(meshes, [m.key for m in minfo if not len(m.triangles)], k or 1.0)
    built.meshes.update(meshes)
    built.mesh_info = minfo
    shapes.update(_volumes(scene, warn))
    _self_lit(scene, shapes, built.meshes)
    built.shapes = shapes
    built.bsdfs = {**table.entries(), **colour_table.entries(), **built.curve_bsdfs}
    built.light_info = linfo
    built.texture_bsdf = dict(table._of_texture)
    if options.materials == "tachyon":
        for k, t in table.texture_of.items():
            built.nearest[k] = matmod.physical_bsdf(scene.textures[t])
        for k, t in colour_table.texture_of.items():
            built.nearest[k] = matmod.vertex_colour_bsdf(scene.textures[t])
    else:
        for k, d in built.bsdfs.items():
            if clipping.unclipped(d) is not d:
                built.nearest[k] = clipping.unclipped(d)
    transparency.warn_unrepresented(scene, [*table.texture_of.values(), *colour_table.texture_of.values()],
                                    options.materials, warn)
    if any(v.get("type", "").startswith("tachyon_") for v in emit.values()):
        phys, _ = lightmod.emitters(scene, "physical", False)
        built.nearest.update({k: v for k, v in phys.items() if emit[k]["type"].startswith("tachyon_")})
    if sensor_nearest is not None:
        built.nearest["sensor"] = sensor_nearest
    built.plugins = tuple(plugins)
    return built
