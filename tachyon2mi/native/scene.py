"""The ``TachyonScene`` API over the native engine (``load(path, engine="mitsuba")``).

``ts.scene`` is a plain ``mi.Scene`` of Mitsuba's shapes; ``ts.params`` adds
Tachyon-named keys (:mod:`.params`); :meth:`NativeScene.render` takes any Mitsuba
integrator.
"""
from __future__ import annotations

import os
from typing import List, Optional

import numpy as np

from ..api import ParamInfo

GRADIENT_KINDS = ("sphere.", "cylinder.", "mesh.", "light.", "camera.")


class NativeScene:
    """Attributes: ``scene`` (``mi.Scene``), ``params``, ``model``, ``built`` (the
    compiler's :class:`~tachyon2mi.native.compiler.Built`), ``spp``, ``engine``
    ("mitsuba")."""

    engine = "mitsuba"

    def __init__(self, model, *, variant: str = "auto", warn=None, threads=None, **options):
        from ..render import select_variant
        select_variant(variant)
        import drjit as dr
        if threads:
            dr.set_thread_count(int(threads))
        from . import options_from
        from .compiler import build
        self.model = model
        self.built = build(model, options_from(options), warn)
        d = self.built.load_dict()
        self.bsdf_objects = {}
        self.texture_bsdf = {}
        self._load(d)
        self.spp = self.built.spp
        from .params import params_for
        self.params = params_for(self)
        self._integrators = {}

    def _load(self, d):
        import mitsuba as mi
        self.scene = mi.load_dict(d)
        self.bsdf_objects = dict(self.built.objects)
        self.texture_bsdf = {t: i for t, i in self.built.texture_bsdf.items() if i in self.bsdf_objects}

    # ------------------------------------------------------------- rendering
    def integrator(self, integrator=None):
        """An ``mi.Integrator`` from an object, a dict, a plugin name, or None (the
        default: ``prb_projective`` when a position key has gradients on, else ``path`` or
        ``volpath``)."""
        import mitsuba as mi
        if isinstance(integrator, mi.Integrator):
            return integrator
        if integrator is None:
            grads = any(k.startswith(GRADIENT_KINDS) for k in self.params.grad_keys())
            d = self.built.default_integrator(grads)
        elif isinstance(integrator, str):
            from .render import integrator_dict
            d = integrator_dict(integrator, self.built)
        else:
            d = self.built.with_film_background(dict(integrator))
        key = repr(sorted(d.items()))
        if key not in self._integrators:
            # a projective integrator keeps its shadow boundary term when guiding fails
            from .guiding import keep_indirect_term
            self._integrators[key] = keep_indirect_term(mi.load_dict(d))
        return self._integrators[key]

    def render(self, spp: Optional[int] = None, seed: int = 0, integrator=None, params=None):
        """Render and return an ``mi.TensorXf`` (H, W, 3), linear, differentiable through
        ``mi.render``. The film background (``background="film"``) is composited over
        the alpha channel."""
        import mitsuba as mi
        integ = self.integrator(integrator)
        if params is None:
            params = self.params.render_params()
        else:
            self.params._sync()
        spp = int(spp) if spp else self.spp
        img = mi.render(self.scene, params, integrator=integ, spp=spp, seed=seed)
        return self._compose(img)

    def _compose(self, img):
        import drjit as dr
        import mitsuba as mi
        ch = img.shape[2]
        if ch < 4:
            return img
        H, W = img.shape[0], img.shape[1]
        idx = dr.arange(mi.UInt32, H * W)
        rgb = [dr.gather(mi.Float, img.array, idx * ch + k) for k in range(3)]
        a = dr.gather(mi.Float, img.array, idx * ch + 3)
        bg = self.built.film_background
        if bg is not None:
            rgb = [rgb[k] + (1 - a) * float(bg[k]) for k in range(3)]
        out = dr.zeros(mi.Float, H * W * 3)
        for k in range(3):
            dr.scatter(out, rgb[k], idx * 3 + k)
        return mi.TensorXf(out, (H, W, 3))

    # ------------------------------------------------------------- helpers
    # kind of each key's first word, and what its gradient is worth (docs/native.md)
    _KINDS = {"sphere": "geometry", "cylinder": "geometry", "mesh": "geometry", "light": "light",
              "camera": "camera", "texture": "texture"}

    def param_names(self, include_mitsuba: bool = False) -> List[ParamInfo]:
        """Every Tachyon key with its kind and gradient: ``exact`` (AD through Mitsuba;
        visibility included with the projective integrators and ``gradients=True``) or, for
        ``camera.*``, ``none`` (Mitsuba 3.9.1 does not differentiate the sensor)."""
        out = []
        curve = getattr(self.params, "_curves", None)
        for k in self.params.tachyon_keys():
            kind = self._KINDS.get(k.split(".", 1)[0], "mitsuba")
            cam = kind == "camera"
            why = "sensor.to_world is not differentiable in Mitsuba 3.9.1" if cam else ""
            if curve is not None and kind == "geometry" and curve.group(k) is not None:
                why = "drawn by a linearcurve (no correct gradients in Mitsuba 3.9.1; gradients=True uses spheres)"
            out.append(ParamInfo(k, kind, "none" if why else "exact", why))
        if include_mitsuba:
            out += [ParamInfo(k, "mitsuba", "raw") for k in self.params.properties]
        return out

    def numpy(self, image) -> np.ndarray:
        import drjit as dr
        a = np.array(dr.detach(image), dtype=np.float32)
        return a.reshape(self.built.height, self.built.width, -1)[..., :3]

    def write(self, image, path, **kwargs) -> str:
        from ..imageio import write_image
        if not isinstance(image, np.ndarray):
            image = self.numpy(image)
        image = np.nan_to_num(np.asarray(image, np.float32), nan=0.0, posinf=0.0, neginf=0.0)
        return write_image(os.fspath(path), image, **kwargs)

    def export(self, path: str, **kwargs) -> List[str]:
        """Write the scene as Mitsuba XML (+ PLY meshes); see :mod:`.export`."""
        from .export import export
        return export(self.built, path, **kwargs)
