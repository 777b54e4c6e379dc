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
from . import camera as cammod, lights as lightmod, materials as matmod, shapes as shapemod

MATERIALS = ("physical", "tachyon")
LIGHTS = ("physical", "tachyon")
BACKGROUNDS = ("auto", "ambient", "emitter", "film")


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
    camera, volpath) or off.
    """
    materials: str = "physical"
    lights: str = "physical"
    gradients: bool = False
    background: str = "auto"
    spp: Optional[int] = None
    fog: str = "medium"

    def check(self):
        from ..errors import SceneError
        for name, allowed in (("materials", MATERIALS), ("lights", LIGHTS), ("background", BACKGROUNDS),
                              ("fog", ("medium", "off"))):
            v = getattr(self, name)
            if v not in allowed:
                raise SceneError(f"native engine: {name}={v!r} is not one of {', '.join(allowed)}")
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
    mesh_info: List[shapemod.MeshInfo] = field(default_factory=list)
    light_info: List[lightmod.LightInfo] = field(default_factory=list)
    plugins: Tuple[str, ...] = ()           # registered (non built-in) plugins the scene names
    texture_bsdf: Dict[int, str] = field(default_factory=dict)   # texture index -> BSDF id
    objects: Dict[str, object] = field(default_factory=dict)     # BSDF id -> object (load_dict)
    nearest: Dict[str, dict] = field(default_factory=dict)       # registered entry -> nearest built-in

    def nearest_builtin(self, key: str) -> dict:
        """The built-in plugin that replaces a registered one (export for Mitsuba's CLI)."""
        return self.nearest[key]
    width: int = 0
    height: int = 0
    spp: int = 16

    @property
    def transparent(self) -> bool:
        return any(d.get("type") == "mask" for d in self.bsdfs.values())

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
        if self.film_background is not None and "environment" in self.emitters:
            d["hide_emitters"] = True
        return d

    def abstract_dict(self, integrator: Optional[dict] = None) -> dict:
        """The scene dict with BSDFs as top-level entries referenced by id (export form;
        meshes still as objects)."""
        d = {"type": "scene", "integrator": integrator or self.default_integrator(self.options.gradients),
             "sensor": self.sensor}
        d.update(self.bsdfs)
        d.update(self.emitters)
        d.update(self.shapes)
        for k, (m, ref) in self.meshes.items():
            d[k] = (m, ref)
        return d

    def load_dict(self, integrator=None) -> dict:
        """The dict for ``mi.load_dict`` in this process: every BSDF instantiated once and
        shared by the shapes that use it, meshes with their BSDF set."""
        import mitsuba as mi
        objs = {k: mi.load_dict(v) for k, v in self.bsdfs.items()}
        self.objects = objs

        def resolve(v):
            if isinstance(v, dict):
                if v.get("type") == "ref" and v.get("id") in objs:
                    return objs[v["id"]]
                return {k: resolve(x) for k, x in v.items()}
            return v
        d = {"type": "scene", "sensor": self.sensor}
        if integrator is None:
            integrator = self.default_integrator(self.options.gradients)
        d["integrator"] = integrator
        d.update(self.emitters)
        for k, v in self.shapes.items():
            d[k] = resolve(v)
        for k, (m, ref) in self.meshes.items():
            m.set_bsdf(objs[ref["id"]])
            d[k] = m
        return d


def _sphere_function():
    """One built-in ``sphere`` per SPHERE: exact, and each keeps its ``sphere.<i>.*`` keys.
    The many-sphere representation (:mod:`.spheres`: one ``linearcurve`` in a world scaled
    by a power of two) is not used here yet: it needs the whole scene scaled by
    :func:`.spheres.scene_scale` (shapes, camera, lights, media) and the parameter keys
    remapped onto its control points, which this compiler does not do (docs/native.md)."""
    from .builtin_spheres import sphere_shapes
    return sphere_shapes, True


def _spheres(scene: model.Scene, bsdf_ref, variant: str, built: Built) -> Dict[str, dict]:
    s = scene.geometry.spheres
    out: Dict[str, dict] = {}
    if not len(s):
        return out
    fn, builtin = _sphere_function()
    ok = s.radius > 0
    tex = s.texture.astype(np.int64)
    for t in np.unique(tex[ok]):
        sel = np.nonzero(ok & (tex == t))[0]
        ref = bsdf_ref(int(t))
        ref.pop("_tex", None)
        opaque = scene.textures[int(t)].opacity >= 1.0
        c = s.center[sel].astype(np.float32)
        r = s.radius[sel].astype(np.float32)
        if builtin:
            keys = [f"sphere_{i}" for i in sel]
            out.update(fn(c, r, None, bsdf=ref, opaque=opaque, variant=variant, keys=keys))
            built.sphere_keys.update({int(i): f"sphere_{i}" for i in sel})
        else:
            part = fn(c, r, None, bsdf=ref, opaque=opaque, variant=variant)
            out.update({f"spheres_t{t}_{k}": v for k, v in part.items()})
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
    out = {}
    for i, v in enumerate(load_volumes(scene, warn)):
        out[f"scalarvol_{i}"] = box_shape_dict(v, None, medium_dict(v, None, albedo="heat"))
    return out


def build(scene: model.Scene, options: NativeOptions = NativeOptions(), warn=None) -> Built:
    """Compile ``scene`` for the native engine. Needs a Mitsuba variant set."""
    import mitsuba as mi
    options.check()
    W, H = scene.resolution
    spp = options.spp or max(16, scene.camera.antialiasing + 1)
    plugins = []
    if options.materials == "tachyon":
        from . import plugins as plug
        plug.register()
        make = plug.tachyon_look_dict
        plugins.append(plug.BSDF_NAME)
    else:
        make = matmod.physical_bsdf
    from .texbake import texture_boxes
    boxes = texture_boxes(scene)
    table = matmod.BSDFTable(make, images=scene.images, boxes=boxes)
    colour_table = matmod.BSDFTable(
        matmod.vertex_colour_bsdf if options.materials != "tachyon" else plug.tachyon_look_vertex_dict,
        prefix="bsdf_vc")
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
    sensor = cammod.sensor_dict(scene, W, H, spp, warn)
    # shapes that move may enter the view from outside it (Mitsuba's projective integrators)
    sensor["film"]["sample_border"] = bool(options.gradients)
    medium = _fog(scene, options, warn)
    if medium is not None:
        sensor["medium"] = medium
    built = Built(scene, options, {}, {}, {}, emit, sensor, medium, film_bg, width=W, height=H, spp=spp)
    shapes: Dict[str, dict] = {}
    shapes.update(_spheres(scene, bsdf_ref, mi.variant(), built))
    shapes.update(shapemod.cylinders(scene, bsdf_ref))
    c = scene.geometry.cylinders
    built.cylinder_keys = {i: f"cylinder_{i}" for i in range(len(c)) if f"cylinder_{i}" in shapes}
    shapes.update(shapemod.planes(scene, bsdf_ref))
    for k, v in shapemod.rings_and_boxes(scene, bsdf_ref).items():
        if isinstance(v, tuple):
            built.meshes[k] = v
        else:
            shapes[k] = v
    meshes, minfo = shapemod.meshes(scene, bsdf_ref, vc_ref)
    built.meshes.update(meshes)
    built.mesh_info = minfo
    shapes.update(_volumes(scene, warn))
    _self_lit(scene, shapes, built.meshes)
    built.shapes = shapes
    built.bsdfs = {**table.entries(), **colour_table.entries()}
    built.light_info = linfo
    built.texture_bsdf = dict(table._of_texture)
    if options.materials == "tachyon":
        for k, t in table.texture_of.items():
            built.nearest[k] = matmod.physical_bsdf(scene.textures[t])
        for k, t in colour_table.texture_of.items():
            built.nearest[k] = matmod.vertex_colour_bsdf(scene.textures[t])
    if any(v.get("type", "").startswith("tachyon_") for v in emit.values()):
        phys, _ = lightmod.emitters(scene, "physical", False)
        built.nearest.update({k: v for k, v in phys.items() if emit[k]["type"].startswith("tachyon_")})
    built.plugins = tuple(plugins)
    return built
