"""The opt-in registered plugins of the native engine (``materials="tachyon"``,
``lights="tachyon"``). Registered from Python, so Mitsuba's own command-line renderer
cannot load them (the export writes a ``.builtin.xml`` beside for it).

``tachyon_look`` (BSDF): Tachyon's material as a BSDF Mitsuba's ``path``/``prb`` sample
correctly. Per unit of incoming light (Tachyon's lights are π·COLOR here, see
:mod:`.lights`): a Lambertian lobe Kd·C/π, a Blinn highlight lobe
PHONG·(N·H)^e/(π·cosθo) (PHONG × C for METAL) so that f·cosθo·π = PHONG·(N·H)^e as in
Tachyon §6.3, a mirror (delta reflection) of weight SPECULAR and a straight-through
(null, as ``mask``'s) of weight 1 − α'. Tachyon's transparency modes (§6.1, §6.5;
:mod:`.transparency`): the surface lobes and the mirror are scaled by α' with ``vmd``
and unscaled otherwise, α' is the RASTER3D formula with ``r3d``, ``skip``
(-trans_max_surfaces 0) hides the surface from all but shadow rays, and the null
transmission shadow rays see is Tachyon's shadow factor. ``outline``/``outline_width``
scale the diffuse lobe by VMD's edge factor (§6.4, :mod:`.outline`). Both smooth lobes are sampled with one cosine-weighted hemisphere (the
pdf every method reports), the delta lobes with their weights' probabilities. Two-sided.
The colour is a texture (``rgb``, ``mesh_attribute``) or Tachyon's texture function
(``texfunc`` 1..9 with the texture's frame and image file as properties).

``tachyon_point`` / ``tachyon_directional`` (emitters): a point (or spot) light whose
irradiance does not fall off with distance — COLOR·atten(d)·spot(γ) with Tachyon's
ATTENUATION and linear spot ramp (§6.2) — and a directional light (the built-in one,
re-registered under this name so the XML says which look it had).
"""
from __future__ import annotations

import math

import numpy as np

BSDF_NAME = "tachyon_look"
EMITTER_NAMES = ("tachyon_point", "tachyon_directional")
_registered = {}


def _kinds():
    from .. import model
    return {"tachyon_point": (model.PointLight,), "tachyon_directional": (model.DirectionalLight,)}


class _Kinds(dict):
    def __getitem__(self, k):
        return _kinds()[k]


EMITTER_KINDS = _Kinds()


def _rgb(c):
    return {"type": "rgb", "value": [float(x) for x in c]}


def tachyon_look_dict(tex, colour=None, settings=None) -> dict:
    """``settings``: the scene's :class:`~tachyon2mi.model.Settings` (transparency modes,
    shadow filtering; :mod:`.transparency`)."""
    from .. import model
    from .transparency import look_properties
    d = {"type": BSDF_NAME, "color": colour if colour is not None else _rgb(tex.color),
         "diffuse": float(tex.diffuse), "specular": float(tex.specular), "opacity": float(tex.opacity),
         "phong": float(tex.phong), "phong_size": float(tex.phong_size),
         "metal": tex.phong_type == "metal"}
    d.update(look_properties(tex, settings if settings is not None else model.Settings()))
    if tex.texfunc and colour is None and tex.texfunc in range(1, 10):
        d.update(texfunc=int(tex.texfunc), tex_center=list(map(float, tex.center)),
                 tex_rotate=list(map(float, tex.rotate)), tex_scale=list(map(float, tex.scale)),
                 tex_uaxis=list(map(float, tex.uaxis)), tex_vaxis=list(map(float, tex.vaxis)),
                 tex_waxis=list(map(float, tex.waxis)))
        if tex.image_path:
            d["tex_image"] = str(tex.image_path)
    return d


def tachyon_look_vertex_dict(tex, settings=None) -> dict:
    d = tachyon_look_dict(tex, {"type": "mesh_attribute", "name": "vertex_color"}, settings)
    d["diffuse"] = 1.0          # the vertex colours carry COLOR × DIFFUSE
    return d


def _texfunc_of(props):
    """The Dr.Jit texture function described by a ``tachyon_look``'s properties."""
    from .. import model, texfuncs
    if not props.has_property("texfunc"):
        return None
    v = lambda n: tuple(float(x) for x in props.get(n))
    tex = model.Texture(texfunc=int(props.get("texfunc")), center=v("tex_center"), rotate=v("tex_rotate"),
                        scale=v("tex_scale"), uaxis=v("tex_uaxis"), vaxis=v("tex_vaxis"), waxis=v("tex_waxis"))
    image = None
    if tex.texfunc in (7, 8, 9):
        from .. import images as imgload
        path = props.get("tex_image") if props.has_property("tex_image") else None
        image = imgload.stand_in() if not path else imgload.load_texture_image(path)
        if isinstance(image, imgload.StandIn):
            image = image.data
    return texfuncs.build(tex, image)


def _classes():
    import drjit as dr
    import mitsuba as mi
    from . import outline as _outline
    from .transparency import MINCONTRIB as _MINCONTRIB, SHADOW_OPAQUE as _SHADOW_OPAQUE

    two = mi.BSDFFlags.FrontSide | mi.BSDFFlags.BackSide

    class TachyonLook(mi.BSDF):
        def __init__(self, props):
            mi.BSDF.__init__(self, props)
            self.color = props.get_texture("color", 1.0)
            f = lambda n, d: mi.Float(float(props.get(n, d)))
            self.diffuse = f("diffuse", 0.9)
            self.specular = f("specular", 0.0)
            self.opacity = f("opacity", 1.0)
            self.phong = f("phong", 0.0)
            self.phong_size = f("phong_size", 100.0)
            self.metal = bool(props.get("metal", False))
            # transparency modes and outline (tachyon2mi/native/transparency.py, outline.py)
            self.vmd = bool(props.get("vmd", False))
            self.r3d = bool(props.get("r3d", False))
            self.skip = bool(props.get("skip", False))
            self.shadow_filter = bool(props.get("shadow_filter", True))
            self.outline = float(props.get("outline", 0.0))
            self.outline_width = float(props.get("outline_width", 0.0))
            self.texfunc = _texfunc_of(props)
            # straight-through is a null interaction (as ``mask``'s): volpath counts no
            # bounce for it and lets its shadow rays through eval_null_transmission
            self.m_components = [mi.BSDFFlags.DiffuseReflection | two, mi.BSDFFlags.GlossyReflection | two,
                                 mi.BSDFFlags.DeltaReflection | two, mi.BSDFFlags.Null | two]
            self.m_flags = (self.m_components[0] | self.m_components[1] | self.m_components[2]
                            | self.m_components[3])

        def _col(self, si, active):
            c = self.color.eval(si, active)
            if self.texfunc is not None:
                c = self.texfunc.eval(si.p, si.t, mi.Color3f(c), active)
            return mi.Color3f(c)

        def _mix(self, si):
            """(s, t, o): the scale of what the surface shows itself (lobes, mirror), the
            straight-through weight 1 − α' and the outline factor of the diffuse lobe
            (spec §6.1, §6.4, §6.5; tachyon2mi/native/transparency.py)."""
            cos_v = dr.abs(si.wi.z)
            o = _outline.drjit_factor(cos_v, self.outline, self.outline_width)
            a = self.opacity
            if self.r3d:
                a = 0.25 * dr.square(1.0 + dr.cos(dr.pi * (1.0 - self.opacity) * cos_v))
            shows_t = self.opacity < 1.0 - _MINCONTRIB
            t = dr.select(shows_t, 1.0 - a, 0.0)
            s = dr.select(shows_t, a, 1.0) if self.vmd else mi.Float(1.0)
            if self.skip:               # -trans_max_surfaces 0: the surface is passed by
                s, t = mi.Float(0.0), mi.Float(1.0)
            return s, t, o

        def _weights(self, si, active):
            c = self._col(si, active)
            s, t, o = self._mix(si)
            lum = mi.luminance(c)
            wd = s * (self.diffuse * lum * o + self.phong)
            wm = s * self.specular
            wt = t
            tot = dr.maximum(wd + wm + wt, 1e-8)
            return c, wd / tot, wm / tot, wt / tot, s, t, o

        def _smooth(self, si, c, wi, wo, s, o):
            """f · cosθo of the two smooth lobes, in the local frame with wi.z > 0."""
            cos_o = wo.z
            fd = c * (self.diffuse / dr.pi) * o
            h = dr.normalize(wi + wo)
            nh = dr.maximum(h.z, 0.0)
            spec = self.phong * dr.power(nh, self.phong_size) / dr.pi
            fp = (c * spec) if self.metal else mi.Color3f(spec)
            val = (fd * cos_o + fp) * s
            return dr.select(cos_o > 0, val, 0.0)

        @staticmethod
        def _side(si):
            flip = si.wi.z < 0
            wi = mi.Vector3f(si.wi.x, si.wi.y, dr.abs(si.wi.z))
            return flip, wi

        def sample(self, ctx, si, sample1, sample2, active=True):
            c, pd, pm, pt, s, t, o = self._weights(si, active)
            flip, wi = self._side(si)
            en_s = ctx.is_enabled(mi.BSDFFlags.DiffuseReflection) or ctx.is_enabled(mi.BSDFFlags.GlossyReflection)
            en_m = ctx.is_enabled(mi.BSDFFlags.DeltaReflection)
            en_t = ctx.is_enabled(mi.BSDFFlags.Null)
            pd = pd if en_s else mi.Float(0.0)
            pm = pm if en_m else mi.Float(0.0)
            pt = pt if en_t else mi.Float(0.0)
            tot = dr.maximum(pd + pm + pt, 1e-8)
            pd, pm, pt = pd / tot, pm / tot, pt / tot
            pick_s = sample1 < pd
            pick_m = ~pick_s & (sample1 < pd + pm)
            bs = dr.zeros(mi.BSDFSample3f)
            wo_s = mi.warp.square_to_cosine_hemisphere(sample2)
            wo_m = mi.Vector3f(-wi.x, -wi.y, wi.z)
            wo_t = -wi
            wo = dr.select(pick_s, wo_s, dr.select(pick_m, wo_m, wo_t))
            pdf_s = pd * mi.warp.square_to_cosine_hemisphere_pdf(wo_s)
            bs.pdf = dr.select(pick_s, pdf_s, dr.select(pick_m, pm, pt))
            bs.eta = 1.0
            bs.sampled_component = dr.select(pick_s, mi.UInt32(0), dr.select(pick_m, mi.UInt32(2), mi.UInt32(3)))
            bs.sampled_type = dr.select(pick_s, mi.UInt32(+mi.BSDFFlags.DiffuseReflection),
                                        dr.select(pick_m, mi.UInt32(+mi.BSDFFlags.DeltaReflection),
                                                  mi.UInt32(+mi.BSDFFlags.Null)))
            f_s = self._smooth(si, c, wi, wo_s, s, o)
            w = dr.select(pick_s, f_s / dr.maximum(pdf_s, 1e-12),
                          dr.select(pick_m, mi.Color3f(s * self.specular / dr.maximum(pm, 1e-12)),
                                    mi.Color3f(t / dr.maximum(pt, 1e-12))))
            bs.wo = mi.Vector3f(wo.x, wo.y, dr.select(flip, -wo.z, wo.z))
            ok = active & (bs.pdf > 0)
            return bs, dr.select(ok, w, 0.0)

        def eval(self, ctx, si, wo, active=True):
            if not (ctx.is_enabled(mi.BSDFFlags.DiffuseReflection) or ctx.is_enabled(mi.BSDFFlags.GlossyReflection)):
                return mi.Color3f(0.0)
            c = self._col(si, active)
            s, _, o = self._mix(si)
            flip, wi = self._side(si)
            wo_l = mi.Vector3f(wo.x, wo.y, dr.select(flip, -wo.z, wo.z))
            return dr.select(active, self._smooth(si, c, wi, wo_l, s, o), 0.0)

        def pdf(self, ctx, si, wo, active=True):
            if not (ctx.is_enabled(mi.BSDFFlags.DiffuseReflection) or ctx.is_enabled(mi.BSDFFlags.GlossyReflection)):
                return mi.Float(0.0)
            _, pd, pm, pt, _, _, _ = self._weights(si, active)
            en_m = ctx.is_enabled(mi.BSDFFlags.DeltaReflection)
            en_t = ctx.is_enabled(mi.BSDFFlags.Null)
            tot = dr.maximum(pd + (pm if en_m else 0.0) + (pt if en_t else 0.0), 1e-8)
            flip, _ = self._side(si)
            z = dr.select(flip, -wo.z, wo.z)
            p = (pd / tot) * mi.warp.square_to_cosine_hemisphere_pdf(mi.Vector3f(wo.x, wo.y, z))
            return dr.select(active & (z > 0), p, 0.0)

        def eval_pdf(self, ctx, si, wo, active=True):
            return self.eval(ctx, si, wo, active), self.pdf(ctx, si, wo, active)

        def eval_null_transmission(self, si, active=True):
            """What a shadow ray keeps crossing this surface (volpath): Tachyon's shadow
            factor, 1 − OPACITY below 0.99999 with filtering on, whatever the shading mode
            (spec §6.5)."""
            through = (1.0 - self.opacity) if self.shadow_filter else mi.Float(1.0)
            return mi.Color3f(dr.select(self.opacity >= _SHADOW_OPAQUE, 0.0, through))

        def traverse(self, cb):
            cb.put("color", self.color, mi.ParamFlags.Differentiable)
            for n in ("diffuse", "specular", "opacity", "phong"):
                cb.put(n, getattr(self, n), mi.ParamFlags.Differentiable)
            cb.put("phong_size", self.phong_size, mi.ParamFlags.NonDifferentiable)

        def parameters_changed(self, keys):
            pass

        def to_string(self):
            return "TachyonLook[]"

    class TachyonPoint(mi.Emitter):
        """A point/spot light without 1/d² (Tachyon §6.2)."""

        def __init__(self, props):
            mi.Emitter.__init__(self, props)
            self.position = mi.Point3f(props.get("position", [0.0, 0.0, 0.0]))
            self.color = mi.Color3f(*[float(x) for x in props.get("color", [1.0, 1.0, 1.0])])
            self.kc = mi.Float(float(props.get("kc", 1.0)))
            self.kl = mi.Float(float(props.get("kl", 0.0)))
            self.kq = mi.Float(float(props.get("kq", 0.0)))
            self.spot = props.has_property("direction")
            d = np.asarray(props.get("direction", [0.0, 0.0, 1.0]), np.float64)
            self.direction = mi.Vector3f(*[float(x) for x in d / max(np.linalg.norm(d), 1e-30)])
            deg = math.pi / 180.0
            self.start = mi.Float(float(props.get("falloff_start", 0.0)) * deg)
            self.end = mi.Float(float(props.get("falloff_end", 0.0)) * deg)
            self.m_flags = mi.EmitterFlags.DeltaPosition

        def _value(self, it, d_to_light, dist, active):
            col = mi.Color3f(self.color)
            att = 1.0 / dr.maximum(self.kc + (self.kl + self.kq * dist) * dist, 1e-12)
            v = col * att
            if self.spot:
                g = dr.acos(dr.clip(dr.dot(-d_to_light, dr.normalize(self.direction)), -1.0, 1.0))
                ramp = dr.select(g <= self.start, 1.0,
                                 dr.select(g > self.end, 0.0,
                                           1.0 - (g - self.start) / dr.maximum(self.end - self.start, 1e-12)))
                v = v * ramp
            return v

        def sample_direction(self, it, sample, active=True):
            ds = dr.zeros(mi.DirectionSample3f)
            ds.p = self.position
            v = self.position - it.p
            dist = dr.norm(v)
            ds.d = v / dr.maximum(dist, 1e-12)
            ds.dist = dist
            ds.pdf = 1.0
            ds.delta = True
            ds.time = it.time
            ds.emitter = mi.EmitterPtr(self)
            return ds, dr.select(active, self._value(it, ds.d, dist, active), 0.0)

        def pdf_direction(self, it, ds, active=True):
            return mi.Float(0.0)

        def eval_direction(self, it, ds, active=True):
            return dr.select(active, self._value(it, ds.d, ds.dist, active), 0.0)

        def eval(self, si, active=True):
            return mi.Color3f(0.0)

        def sample_ray(self, time, sample1, sample2, sample3, active=True):
            return dr.zeros(mi.Ray3f), mi.Color3f(0.0)

        def sample_position(self, time, sample, active=True):
            ps = dr.zeros(mi.PositionSample3f)
            ps.p = self.position
            ps.pdf = 1.0
            ps.delta = True
            return ps, mi.Color3f(1.0)

        def pdf_position(self, ps, active=True):
            return mi.Float(0.0)

        def sample_wavelengths(self, si, sample, active=True):
            return mi.Color3f(0.0), mi.Color3f(1.0)

        def traverse(self, cb):
            cb.put("position", self.position, mi.ParamFlags.NonDifferentiable)
            cb.put("color", self.color, mi.ParamFlags.Differentiable)
            if self.spot:
                cb.put("direction", self.direction, mi.ParamFlags.NonDifferentiable)

        def parameters_changed(self, keys):
            pass

        def to_string(self):
            return "TachyonPoint[]"

    return TachyonLook, TachyonPoint


def register() -> None:
    """Register ``tachyon_look``, ``tachyon_point``, ``tachyon_directional`` and
    ``tachyon_clip`` (:mod:`.clipping`) for the active Mitsuba variant (idempotent)."""
    import mitsuba as mi
    from ..render import registration_variant
    v = registration_variant()
    if v in _registered:
        return
    look, point = _classes()
    mi.register_bsdf(BSDF_NAME, lambda props: look(props))
    mi.register_emitter("tachyon_point", lambda props: point(props))

    def directional(props):
        d = {"type": "directional"}
        for n in ("direction", "irradiance"):
            if props.has_property(n):
                d[n] = props.get(n)
        return mi.load_dict(d)
    mi.register_emitter("tachyon_directional", directional)
    from . import clipping
    clipping.register()                 # tachyon_clip (clip groups), so one call registers all
    _registered[v] = (look, point)
