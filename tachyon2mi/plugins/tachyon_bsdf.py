"""The ``tachyon`` BSDF: Tachyon's texture model (spec §6.1–§6.5) as a Mitsuba plugin."""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

MINCONTRIB = 0.001959          # spec §6: contributions below this are skipped


class TachyonBSDF(mi.BSDF):
    r"""
    .. _bsdf-tachyon:

    Tachyon texture (:monosp:`tachyon`)
    -----------------------------------

    .. pluginparameters::

     * - ambient, diffuse, specular, opacity
       - |float|
       - Tachyon's Ka, Kd, Ks (mirror weight, *not* a highlight) and opacity
         (defaults 0.1, 0.9, 0, 1).
     * - phong, phong_size
       - |float|
       - Highlight weight and exponent (defaults 0 and 100).
     * - metal
       - |bool|
       - PHONG METAL: the highlight takes the texture colour (default false).
     * - color
       - |spectrum|
       - The texture colour (default white).

    One instance holds a *table* of textures: the compiler fills it with every texture
    of a scene (:meth:`set_table`) and the Tachyon integrator gathers a hit's row by
    texture index, so a scene needs one instance however many textures it has. Loaded
    from a dictionary it holds a single row:

    .. code-block:: python

        bsdf = mi.load_dict({'type': 'tachyon', 'diffuse': 0.7, 'phong': 0.5,
                             'color': [1, 0, 0]})

    Units are Tachyon's: the diffuse lobe is ``Kd·C·cos θ`` with no 1/π, so with
    Mitsuba's own integrators a scene is π× brighter than Tachyon draws it; the faithful
    renderer is the ``tachyon`` integrator.

    Parameters exposed to ``mi.traverse`` (all differentiable except ``phong_size``):
    ``ambient, diffuse, specular, opacity, phong, color`` — arrays with one entry per
    table row (``color`` has 3 per row, RGB interleaved).
    """

    def __init__(self, props=None):
        props = props if props is not None else mi.Properties()
        mi.BSDF.__init__(self, props)
        get = lambda k, d: float(props.get(k, d)) if props.has_property(k) else d
        color = props.get("color", None) if props.has_property("color") else None
        if color is None:
            rgb = [1.0, 1.0, 1.0]
        else:
            try:
                rgb = [float(c) for c in color]
            except TypeError:
                rgb = [float(color)] * 3
        self.set_table(dict(
            ambient=np.array([get("ambient", 0.1)]), diffuse=np.array([get("diffuse", 0.9)]),
            specular=np.array([get("specular", 0.0)]), opacity=np.array([get("opacity", 1.0)]),
            phong=np.array([get("phong", 0.0)]), phong_size=np.array([get("phong_size", 100.0)]),
            metal=np.array([1.0 if props.get("metal", False) else 0.0]) if props.has_property("metal") else np.array([0.0]),
            r3d=np.array([0.0]), outline=np.array([0.0]), outline_width=np.array([0.0]),
            color=np.array([rgb], np.float64)))
        flags = mi.BSDFFlags.FrontSide | mi.BSDFFlags.BackSide
        self.m_components = [mi.BSDFFlags.DiffuseReflection | flags,
                             mi.BSDFFlags.GlossyReflection | flags,
                             mi.BSDFFlags.DeltaReflection | flags,
                             mi.BSDFFlags.DeltaTransmission | flags]
        self.m_flags = (self.m_components[0] | self.m_components[1]
                        | self.m_components[2] | self.m_components[3])
        self.texfuncs = []          # [(slot, evaluator)] set by the compiler
        self.prim_tex = None        # global primitive -> texture row (for Mitsuba's integrators)
        self.shape_base = None

    # ------------------------------------------------------------------ table
    def set_table(self, cols: dict) -> None:
        """Replace the texture table; ``cols`` maps field -> numpy column."""
        F = lambda a: mi.Float(np.asarray(a, np.float32).ravel())
        self.ambient = F(cols["ambient"])
        self.diffuse = F(cols["diffuse"])
        self.specular = F(cols["specular"])
        self.opacity = F(cols["opacity"])
        self.phong = F(cols["phong"])
        self.phong_size = F(cols["phong_size"])
        self.metal = F(cols["metal"])
        self.r3d = F(cols["r3d"])
        self.outline = F(cols["outline"])
        self.outline_width = F(cols["outline_width"])
        self.color = F(np.asarray(cols["color"], np.float32).reshape(-1, 3))
        self.rows = len(np.asarray(cols["ambient"]).ravel())

    def row(self, tex: mi.UInt32, active=True):
        """The texture parameters of row ``tex`` (a dict of gathered arrays)."""
        g = lambda a: dr.gather(mi.Float, a, tex, active)
        c = mi.Color3f(dr.gather(mi.Float, self.color, tex * 3 + 0, active),
                       dr.gather(mi.Float, self.color, tex * 3 + 1, active),
                       dr.gather(mi.Float, self.color, tex * 3 + 2, active))
        return dict(ambient=g(self.ambient), diffuse=g(self.diffuse), specular=g(self.specular),
                    opacity=g(self.opacity), phong=g(self.phong), phong_size=g(self.phong_size),
                    metal=g(self.metal), r3d=g(self.r3d), outline=g(self.outline),
                    outline_width=g(self.outline_width), color=c)

    def texture_color(self, tex, slot, p_world, opticdist, color, active):
        """Colour of the texture function at ``p_world`` (spec §8); ``color`` is COLOR."""
        c = mi.Color3f(color)
        for k, fn in self.texfuncs:
            m = active & (slot == k)
            c = dr.select(m, fn.eval(p_world, opticdist, color, m), c)
        return c

    # ------------------------------------------------------- Mitsuba interface
    def _row_at(self, si, active):
        if self.prim_tex is None:
            tex = mi.UInt32(0)
        else:
            sid = dr.reinterpret_array(mi.UInt32, si.shape)
            base = dr.gather(mi.UInt32, self.shape_base, sid, active)
            tex = dr.gather(mi.UInt32, self.prim_tex, base + si.prim_index, active)
        return self.row(tex, active)

    def eval(self, ctx, si, wo, active=True):
        r = self._row_at(si, active)
        cos_o = mi.Frame3f.cos_theta(wo)
        cos_i = mi.Frame3f.cos_theta(si.wi)
        # two-sided: shade the side the viewer is on
        same = cos_o * cos_i > 0
        cos = dr.abs(cos_o)
        diffuse = r["color"] * r["diffuse"] * cos
        h = dr.normalize(wo + si.wi)
        nh = dr.abs(mi.Frame3f.cos_theta(h))
        hl = dr.select(nh > MINCONTRIB, dr.power(nh, r["phong_size"]), 0.0) * r["phong"]
        hl_col = dr.select(r["metal"] > 0.5, r["color"], mi.Color3f(1.0))
        value = diffuse + hl * hl_col
        return dr.select(active & same, value, 0.0)

    def pdf(self, ctx, si, wo, active=True):
        cos = mi.Frame3f.cos_theta(wo) * dr.sign(mi.Frame3f.cos_theta(si.wi))
        return dr.select(active & (cos > 0), mi.warp.square_to_cosine_hemisphere_pdf(
            mi.Vector3f(wo.x, wo.y, dr.abs(wo.z))), 0.0)

    def eval_pdf(self, ctx, si, wo, active=True):
        return self.eval(ctx, si, wo, active), self.pdf(ctx, si, wo, active)

    def sample(self, ctx, si, sample1, sample2, active=True):
        r = self._row_at(si, active)
        ks = r["specular"]
        kt = 1.0 - r["opacity"]
        want_r = ctx.is_enabled(mi.BSDFFlags.DeltaReflection)
        want_t = ctx.is_enabled(mi.BSDFFlags.DeltaTransmission)
        want_d = ctx.is_enabled(mi.BSDFFlags.DiffuseReflection)
        pr = ks if want_r else mi.Float(0.0)
        pt = kt if want_t else mi.Float(0.0)
        pd = mi.Float(1.0) if want_d else mi.Float(0.0)
        total = pr + pt + pd
        u = sample1 * total
        bs = mi.BSDFSample3f()
        choose_r = u < pr
        choose_t = ~choose_r & (u < pr + pt)
        choose_d = ~choose_r & ~choose_t
        sgn = dr.sign(mi.Frame3f.cos_theta(si.wi))
        wd = mi.warp.square_to_cosine_hemisphere(sample2)
        wd = mi.Vector3f(wd.x, wd.y, wd.z * sgn)
        bs.wo = dr.select(choose_r, mi.reflect(si.wi), dr.select(choose_t, -si.wi, wd))
        bs.pdf = dr.select(choose_d, mi.warp.square_to_cosine_hemisphere_pdf(
            mi.Vector3f(wd.x, wd.y, dr.abs(wd.z))) * pd / total,
            dr.select(choose_r, pr, pt) / total)
        bs.eta = 1.0
        bs.sampled_type = dr.select(choose_r, mi.UInt32(+mi.BSDFFlags.DeltaReflection),
                                    dr.select(choose_t, mi.UInt32(+mi.BSDFFlags.DeltaTransmission),
                                              mi.UInt32(+mi.BSDFFlags.DiffuseReflection)))
        bs.sampled_component = dr.select(choose_r, mi.UInt32(2), dr.select(choose_t, mi.UInt32(3), mi.UInt32(0)))
        prob = dr.select(choose_r, pr, dr.select(choose_t, pt, pd)) / total
        w_delta = dr.select(choose_r, ks, kt) / dr.maximum(prob, 1e-12)
        w_diff = r["color"] * r["diffuse"] * total / dr.maximum(pd, 1e-12)
        weight = dr.select(choose_d, w_diff, mi.Color3f(w_delta))
        return bs, dr.select(active & (total > 0), weight, 0.0)

    def eval_attribute_3(self, name, si, active=True):
        if name == "ambient":
            r = self._row_at(si, active)
            return r["color"] * r["ambient"]
        return mi.Color3f(0.0)

    def traverse(self, cb):
        D, N = mi.ParamFlags.Differentiable, mi.ParamFlags.NonDifferentiable
        for k in ("ambient", "diffuse", "specular", "opacity", "phong", "color"):
            cb.put(k, getattr(self, k), D)
        cb.put("phong_size", self.phong_size, N)
        cb.put("metal", self.metal, N)

    def parameters_changed(self, keys=[]):
        pass

    def to_string(self):
        return f"TachyonBSDF[rows={self.rows}]"


mi.register_bsdf("tachyon", lambda props: TachyonBSDF(props))

VARIANT = mi.variant()
