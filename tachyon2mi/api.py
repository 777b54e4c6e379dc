"""Differentiable tweaking of Tachyon scenes from Python.

.. code-block:: python

    import drjit as dr, mitsuba as mi, tachyon2mi

    ts = tachyon2mi.load("scene.dat", spp=1, resolution=(64, 48))
    p = ts.params                                  # an mi.SceneParameters
    p["texture.red.color"] = mi.Color3f(0.2, 0.8, 0.1)
    p.update()
    img = ts.render()                              # mi.TensorXf (H, W, 3), linear

    opt = mi.ad.Adam(lr=0.05)
    opt["texture.red.color"] = p["texture.red.color"]
    p.update(opt)
    for it in range(50):
        loss = dr.mean(dr.square(ts.render() - target), axis=None)
        dr.backward(loss)
        opt.step()
        p.update(opt)

Parameter keys use Tachyon's names (:meth:`TachyonScene.param_names` lists them with
their kind and gradient quality):

* ``texture.<name>.color|ambient|diffuse|specular|opacity|phong|phong_size`` — one
  variable per texture. ``<name>`` is the TEXDEF name, ``inline<k>`` for the k-th inline
  texture body (order of first appearance) or ``default``. ``color`` is an
  ``mi.Color3f``, the others ``mi.Float`` of width 1. The BSDF's table columns are
  *assembled* from these variables before each render, so gradients reach them.
* ``light.<i>.color`` and ``light.<i>.position`` (point lights, **world** coordinates) or
  ``light.<i>.direction`` (directional lights), in the order of the LIGHT statements.
* ``fog.density``, ``fog.color``, ``background``.
* Mitsuba's own keys (``mi.traverse(scene)``) stay reachable under their usual names.

Gradient quality ("exact" / "biased" / "refused"):

* exact — textures, light colours, fog, background: the image is a smooth function of
  them (up to Tachyon's MINCONTRIB gates, which switch a term off below 0.001959).
* biased — light positions and directions: plain AD does not see visibility changes
  (shadow edges move), so the gradient misses those pixels. The first time such a key is
  rendered with gradients on it, a :class:`BiasedGradientWarning` is issued.
* refused — ``camera.center|viewdir|updir|zoom`` and ``spheres.center|radius|color``:
  reading or writing them raises :class:`UnsupportedParameter`. Primary rays are built
  from a host-side camera frame, and sphere proxies in Mitsuba's BVH would not move with
  the analytic sphere tables, so gradients (and even values) would be wrong.

Limits: the render structure decided at compile time stays fixed. A texture whose
opacity is 1 when loaded is traced as opaque geometry (its spheres go into the opaque
proxy set), so making it transparent later is not faithful; keep opacity changes within
(0, 1) for textures that start transparent. Changing a light's colour does not recolour
its visible ``RAD`` sphere's position, only its colour; moving a light does not move
that sphere.
"""
from __future__ import annotations

import os
import warnings
from dataclasses import dataclass
from typing import Dict, List, Optional

import numpy as np

from .errors import SceneError

EXACT, BIASED, REFUSED = "exact", "biased", "refused"
TEXTURE_FIELDS = ("color", "ambient", "diffuse", "specular", "opacity", "phong", "phong_size")


class UnsupportedParameter(KeyError):
    """A parameter key that exists in Tachyon's vocabulary but cannot be changed here."""

    def __str__(self):
        return str(self.args[0]) if self.args else ""


class BiasedGradientWarning(UserWarning):
    """Gradients with respect to this parameter miss visibility changes."""


@dataclass(frozen=True)
class ParamInfo:
    key: str
    kind: str            # texture | light | fog | background | camera | geometry
    gradient: str        # exact | biased | refused
    note: str = ""


_CAMERA_MSG = ("'{key}' is refused: primary rays are generated from the host-side camera "
               "frame (tachyon2mi/plugins/tachyon_camera.py) as constants, so changing it "
               "neither re-renders nor differentiates. Re-load the scene with a changed "
               "CAMERA instead.")
_SPHERE_MSG = ("'{key}' is refused: spheres are found through BVH proxies built at load "
               "time and intersected analytically from the integrator's tables; moving or "
               "growing a sphere beyond its proxy would render wrongly, and plain AD misses "
               "silhouettes. Re-load the scene to change geometry.")


def _ids(v):
    import drjit as dr
    if dr.depth_v(v) > 1:
        return tuple((v[k].index, v[k].index_ad) for k in range(len(v)))
    return (v.index, v.index_ad)


def _grad_on(v) -> bool:
    import drjit as dr
    return bool(dr.grad_enabled(v))


class TachyonParams:
    """Placeholder replaced by the real class on first use (it derives from
    ``mi.SceneParameters``, which needs Mitsuba imported)."""


def _params_class():
    import mitsuba as mi

    class _TachyonParams(mi.SceneParameters):
        """``mi.SceneParameters`` with Tachyon-named keys in front of Mitsuba's own.

        Reading a Tachyon key returns a persistent Dr.Jit variable (``dr.enable_grad`` on
        it works in place, as for Mitsuba's keys); writing it assigns in place. Call
        :meth:`update` after writes, as with any ``mi.SceneParameters`` (renders also
        pick changes up on their own).
        """

        def __init__(self, ts):
            raw = mi.traverse(ts.scene)
            super().__init__(raw.properties, raw.hierarchy)
            self._ts = ts
            self._spec: Dict[str, tuple] = {}      # key -> (kind, status, get, set, note)
            self._refused: Dict[str, str] = {}
            self._warned = set()
            self._build()

        # -------------------------------------------------------------- keys
        def _build(self):
            ts = self._ts
            comp = ts.compiled
            bsdf = comp.bsdf
            for name, row in comp.table.names.items():
                for f in TEXTURE_FIELDS:
                    key = f"texture.{name}.{f}"
                    self._spec[key] = ("texture", EXACT,
                                       (lambda f=f, row=row: bsdf.row_var(f, row)),
                                       (lambda v, f=f, row=row: (self._assign(bsdf.row_var(f, row), v, f == "color"),
                                                                       bsdf.mark_dirty(f, row))),
                                       "")
            integ = comp.integrator
            for i, l in enumerate(integ.lights):
                self._spec[f"light.{i}.color"] = ("light", EXACT, (lambda i=i: integ.light_color[i]),
                                                  (lambda v, i=i: self._assign(integ.light_color[i], v, True)), "")
                if l.kind == "directional":
                    self._spec[f"light.{i}.direction"] = (
                        "light", BIASED, (lambda i=i: integ.light_pos[i]),
                        (lambda v, i=i: self._assign(integ.light_pos[i], v, True)),
                        "travel direction; shadow edges are missed by AD")
                else:
                    self._spec[f"light.{i}.position"] = (
                        "light", BIASED, (lambda i=i: ts._light_world(i)),
                        (lambda v, i=i: (self._assign(ts._light_world(i), v, True), ts._world_dirty.add(i))),
                        "world coordinates; shadow edges are missed by AD")
            self._spec["fog.density"] = ("fog", EXACT, lambda: integ.fog_density,
                                         lambda v: self._assign(integ.fog_density, v, False),
                                         "used by EXP/EXP2 fog")
            self._spec["fog.color"] = ("fog", EXACT, lambda: integ.fog_color,
                                       lambda v: self._assign(integ.fog_color, v, True), "")
            self._spec["background"] = ("background", EXACT, lambda: integ.background,
                                        lambda v: self._assign(integ.background, v, True),
                                        "solid BACKGROUND (not BACKGROUND_GRADIENT)")
            for k in ("center", "viewdir", "updir", "zoom"):
                self._refused[f"camera.{k}"] = _CAMERA_MSG.format(key=f"camera.{k}")
            if len(ts.model.geometry.spheres):
                for k in ("center", "radius", "color"):
                    self._refused[f"spheres.{k}"] = _SPHERE_MSG.format(key=f"spheres.{k}")

        @staticmethod
        def _assign(target, value, vec):
            if vec:
                value = mi.Color3f(value) if isinstance(target, mi.Color3f) else type(target)(value)
            else:
                value = mi.Float(value)
            mi.set_property(target, value)

        def tachyon_keys(self) -> List[str]:
            return list(self._spec)

        def info(self) -> List[ParamInfo]:
            out = [ParamInfo(k, s[0], s[1], s[4]) for k, s in self._spec.items()]
            for k, msg in self._refused.items():
                out.append(ParamInfo(k, "camera" if k.startswith("camera.") else "geometry", REFUSED, msg))
            return out

        def _refuse(self, key):
            raise UnsupportedParameter(self._refused[key])

        # ----------------------------------------------------- mapping protocol
        def __contains__(self, key):
            return key in self._spec or key in self.properties

        def __getitem__(self, key):
            if key in self._spec:
                return self._spec[key][2]()
            if key in self._refused:
                self._refuse(key)
            return super().__getitem__(key)

        def __setitem__(self, key, value):
            if key in self._spec:
                self._spec[key][3](value)
                return
            if key in self._refused:
                self._refuse(key)
            super().__setitem__(key, value)

        def keys(self):
            return list(self._spec) + list(self.properties.keys())

        def __len__(self):
            return len(self._spec) + len(self.properties)

        def __delitem__(self, key):
            if key in self._spec:
                del self._spec[key]
            else:
                super().__delitem__(key)

        def flags(self, key):
            if key in self._spec:
                f = mi.ParamFlags.Differentiable
                if self._spec[key][1] == BIASED:
                    f = f | mi.ParamFlags.Discontinuous
                return f
            return super().flags(key)

        def set_dirty(self, key):
            if key in self._spec:
                return None           # Tachyon keys are re-synced before every render
            return super().set_dirty(key)

        def keep(self, keys):
            if type(keys) is not list:
                keys = [keys]
            import re
            rx = [re.compile(k).match for k in keys]
            self._spec = {k: v for k, v in self._spec.items() if any(r(k) for r in rx)}
            super().keep(keys)

        def update(self, values=None):
            if values is not None:
                for k, v in values.items():
                    if k in self:
                        self[k] = v
            # Mitsuba's own keys: its machinery, on a view without the Tachyon keys
            raw = mi.SceneParameters(self.properties, self.hierarchy)
            raw.update_candidates = self.update_candidates
            raw.nodes_to_update = self.nodes_to_update
            out = raw.update()
            self._ts._sync()
            return out

        # ------------------------------------------------------------ helpers
        def grad_keys(self) -> List[str]:
            """Tachyon keys (already handed out) whose variable has gradients enabled."""
            ts = self._ts
            out = []
            bsdf = ts.compiled.bsdf
            names = {row: name for name, row in ts.compiled.table.names.items()}
            for f, vs in bsdf._rowvars.items():
                for r, v in vs.items():
                    if _grad_on(v) and r in names:
                        out.append(f"texture.{names[r]}.{f}")
            for k, s in self._spec.items():
                if s[0] != "texture" and _grad_on(s[2]()):
                    out.append(k)
            return out

        def warn_biased(self, keys):
            for k in keys:
                s = self._spec.get(k)
                if s is not None and s[1] == BIASED and k not in self._warned:
                    self._warned.add(k)
                    warnings.warn(f"gradients with respect to '{k}' are biased: plain AD does not "
                                  f"see visibility changes ({s[4]})", BiasedGradientWarning, stacklevel=4)

        def subset(self, keys):
            """A plain ``mi.SceneParameters`` holding only ``keys`` (for ``mi.render``)."""
            props = {}
            node = self._ts.compiled.integrator
            for k in keys:
                if k in self._spec:
                    props[k] = (self[k], None, node, self.flags(k))
                else:
                    props[k] = self.properties[k]
            return mi.SceneParameters(props, dict(self.hierarchy))

    return _TachyonParams


_PARAMS_CLS = None


class TachyonScene:
    """A loaded, compiled Tachyon scene ready for (differentiable) rendering.

    Attributes: ``scene`` (the ``mi.Scene``), ``params`` (its parameters, an
    ``mi.SceneParameters`` with Tachyon-named keys; see the module docstring),
    ``model`` (the parsed :class:`tachyon2mi.model.Scene`), ``compiled`` (the compiler's
    :class:`~tachyon2mi.compile.Compiled`), ``spp`` (default samples per pixel).
    """

    def __init__(self, model, *, spp: Optional[int] = None, variant: str = "auto", warn=None,
                 volume: str = "tachyon", threads: Optional[int] = None, bvh: str = "auto",
                 spheres: str = "auto"):
        global _PARAMS_CLS
        if volume != "tachyon":
            # the differentiable scene renders SCALARVOLs with Tachyon's march only; the
            # physical look (--volume physical) is a separate, non-differentiable render
            raise SceneError(f"load(volume={volume!r}): only 'tachyon' is supported here; "
                             "render the physical look with tachyon2mi.render.render("
                             "scene, RenderOptions(volume='physical'))")
        if variant == "scalar_rgb":
            # the scene object exists for gradients, which are a JIT-variant feature
            raise SceneError("load(variant='scalar_rgb'): the differentiable scene needs "
                             "llvm_ad_rgb or cuda_ad_rgb; a scalar render is "
                             "tachyon2mi.render.render(scene, RenderOptions(variant='scalar_rgb'))")
        from .render import select_variant
        select_variant(variant)
        import drjit as dr
        if threads:
            dr.set_thread_count(int(threads))
        from .compile import compile_scene, fast_bvh_of, sphere_grid_of
        self.model = model
        self.compiled = compile_scene(model, spp=spp, warn=warn, fast_bvh=fast_bvh_of(bvh),
                                      sphere_grid=sphere_grid_of(spheres))
        self.scene = self.compiled.scene
        self.spp = self.compiled.spp
        integ = self.compiled.integrator
        self._origin = np.asarray(self.compiled.origin, np.float64)
        self._world = {}
        self._world_ids = {}
        self._world_dirty = set()
        self._light_ids = None
        if _PARAMS_CLS is None:
            _PARAMS_CLS = _params_class()
        self.params = _PARAMS_CLS(self)
        # the BSDF calls this before it gathers texture rows, i.e. at every render level
        self.compiled.bsdf.sync_hooks.append(self._sync_integrator)
        self._integ = integ

    # ------------------------------------------------------------ lights
    def _light_world(self, i: int):
        import drjit as dr
        import mitsuba as mi
        if i not in self._world:
            integ = self.compiled.integrator
            local = np.array([dr.slice(integ.light_pos[i][k]) for k in range(3)], np.float64)
            p = np.asarray(integ.lights[i].position, np.float64) + self._origin
            if not np.allclose(local, np.asarray(integ.lights[i].position), rtol=1e-6, atol=1e-6):
                p = local + self._origin      # already changed through Mitsuba's own key
            self._world[i] = mi.Point3f(*[float(x) for x in p])
            self._world_ids[i] = _ids(self._world[i])
        return self._world[i]

    def _sync_integrator(self):
        """World light positions → the integrator's local ones; light colours → the
        visible light spheres."""
        import drjit as dr
        import mitsuba as mi
        integ = self.compiled.integrator
        for i, w in self._world.items():
            if i in self._world_dirty or _ids(w) != self._world_ids[i] or _grad_on(w):
                self._world_dirty.discard(i)
                o = mi.Vector3f(*[float(x) for x in self._origin])
                mi.set_property(integ.light_pos[i], mi.Vector3f(w) - o)
                self._world_ids[i] = _ids(w)
        ls = integ.light_spheres
        if ls:
            ids = tuple(_ids(c) for c in integ.light_color)
            if ids != self._light_ids or any(_grad_on(c) for c in integ.light_color):
                cols = [integ.light_color[li] for (_, _, li) in ls]
                flat = dr.zeros(mi.Float, 3 * len(cols))
                for j, c in enumerate(cols):
                    for k in range(3):
                        dr.scatter(flat, mi.Float(c[k]), mi.UInt32(3 * j + k))
                integ.t["light_sphere_color"] = flat
                self._light_ids = ids

    def _sync(self):
        self.compiled.bsdf.sync()

    # ------------------------------------------------------------ public API
    def param_names(self, include_mitsuba: bool = False) -> List[ParamInfo]:
        """Every parameter key with its kind and gradient quality.

        Returns a list of :class:`ParamInfo` ``(key, kind, gradient, note)`` where
        ``gradient`` is ``"exact"``, ``"biased"`` (plain AD misses visibility changes) or
        ``"refused"`` (the key raises :class:`UnsupportedParameter`). With
        ``include_mitsuba`` Mitsuba's own keys follow, with kind ``"mitsuba"`` and
        gradient ``"raw"``.
        """
        out = self.params.info()
        if include_mitsuba:
            out += [ParamInfo(k, "mitsuba", "raw") for k in self.params.properties]
        return out

    def render(self, spp: Optional[int] = None, seed: int = 0, params=None):
        """Render and return the image as an ``mi.TensorXf`` (H, W, 3), linear.

        Differentiable: it goes through ``mi.render(scene, params, …)``. Without
        ``params`` the Tachyon keys whose variables have gradients enabled are passed
        (Mitsuba's raw keys too, when theirs are). ``spp`` defaults to the scene's
        ANTIALIASING + 1 (or the ``spp`` given to :func:`load`); 1 spp is deterministic.
        """
        import mitsuba as mi
        p = self.params
        self._sync()
        spp = int(spp) if spp else self.spp
        if params is None:
            keys = p.grad_keys()
            p.warn_biased(keys)
            # Mitsuba's own keys the user enabled gradients on; never the BSDF table
            # columns: they are assembled from the per-texture variables (passing them
            # too would count their gradient twice)
            bsdf = self.compiled.bsdf
            raw = [k for k, v in p.properties.items()
                   if not (v[2] is bsdf and k.rsplit(".", 1)[-1] in TEXTURE_FIELDS)
                   and _grad_on(v[0] if v[1] is None else p[k])]
            if keys or raw:
                params = p.subset(keys + raw)
        else:
            p.warn_biased([k for k in params.keys() if k in p._spec and _grad_on(params[k])])
        if params is None:
            return mi.render(self.scene, spp=spp, seed=seed)
        return mi.render(self.scene, params, spp=spp, seed=seed)

    def numpy(self, image) -> np.ndarray:
        """An image from :meth:`render` as a float32 numpy array (H, W, 3)."""
        import drjit as dr
        a = np.array(dr.detach(image), dtype=np.float32)
        return a.reshape(self.compiled.height, self.compiled.width, 3)

    def write(self, image, path, **kwargs) -> str:
        """Write ``image`` (from :meth:`render`, or a numpy array) as the CLI does
        (:func:`tachyon2mi.imageio.write_image`; keyword arguments go there)."""
        from .imageio import write_image
        if not isinstance(image, np.ndarray):
            image = self.numpy(image)
        image = np.nan_to_num(np.asarray(image, np.float32), nan=0.0, posinf=0.0, neginf=0.0)
        return write_image(os.fspath(path), image, **kwargs)


def _prepare(scene, resolution, overrides):
    from . import overrides as ov
    if overrides is None and resolution is None:
        return scene
    o = overrides if overrides is not None else ov.Overrides()
    if resolution is not None:
        import dataclasses
        o = dataclasses.replace(o, res=(int(resolution[0]), int(resolution[1])))
    return ov.apply(scene, o)


def load(path, *, spp: Optional[int] = None, resolution=None, overrides=None, variant: str = "auto",
         warn=None, volume: str = "tachyon", threads: Optional[int] = None,
         bvh: str = "auto", spheres: str = "auto", engine: str = "faithful", **native) -> TachyonScene:
    """Parse and compile a Tachyon ``.dat`` file for (differentiable) rendering.

    ``engine="mitsuba"``: the native engine (:mod:`tachyon2mi.native`, docs/native.md):
    a scene of Mitsuba's own shapes; further keyword arguments are its options
    (``materials``, ``lights``, ``gradients``, ``background``, ``fog``).

    ``spp``: default samples per pixel (ANTIALIASING + 1 otherwise). ``resolution``:
    ``(W, H)`` as Tachyon's ``-res`` (changes the horizontal field of view as Tachyon
    does). ``overrides``: a :class:`tachyon2mi.overrides.Overrides` (the other command-
    line scene flags). ``variant``: ``auto`` (the CPU, llvm_ad_rgb), ``llvm_ad_rgb`` or ``cuda_ad_rgb`` (unverified).
    ``bvh``: ``auto``, ``high`` or ``fast`` (``--bvh``; an optimisation loop that renders
    a low-resolution preview many times wants ``high``). ``spheres``: ``auto``, ``grid`` or
    ``proxies`` (``--spheres``).
    """
    from .parser import parse
    _engine_of(engine, native)
    scene = parse(path, warn=warn)
    if engine == "mitsuba":
        return _native(_prepare(scene, resolution, overrides), spp, variant, warn, threads, native)
    return TachyonScene(_prepare(scene, resolution, overrides), spp=spp, variant=variant, warn=warn,
                        volume=volume, threads=threads, bvh=bvh, spheres=spheres)


def load_string(text, base_dir: str = ".", *, spp: Optional[int] = None, resolution=None, overrides=None,
                variant: str = "auto", warn=None, volume: str = "tachyon",
                threads: Optional[int] = None, bvh: str = "auto", spheres: str = "auto",
                engine: str = "faithful", **native) -> TachyonScene:
    """Like :func:`load` for scene text; data files resolve against ``base_dir``."""
    from .parser import parse_string
    _engine_of(engine, native)
    scene = parse_string(text, base_dir=base_dir, warn=warn)
    if engine == "mitsuba":
        return _native(_prepare(scene, resolution, overrides), spp, variant, warn, threads, native)
    return TachyonScene(_prepare(scene, resolution, overrides), spp=spp, variant=variant, warn=warn,
                        volume=volume, threads=threads, bvh=bvh, spheres=spheres)


def _engine_of(engine: str, native: dict) -> None:
    if engine not in ("faithful", "mitsuba"):
        raise SceneError(f"load(engine={engine!r}): expected 'faithful' or 'mitsuba'")
    if engine == "faithful" and native:
        raise TypeError(f"unexpected keyword argument(s) {', '.join(sorted(native))} "
                        "(native options need engine='mitsuba')")


def _native(scene, spp, variant, warn, threads, native):
    from .native.scene import NativeScene
    if spp is not None:
        native = {**native, "spp": spp}
    return NativeScene(scene, variant=variant, warn=warn, threads=threads, **native)
