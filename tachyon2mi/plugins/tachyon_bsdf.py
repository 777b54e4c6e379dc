"""The ``tachyon`` BSDF: Tachyon's texture model (spec §6.1–§6.5) as a Mitsuba plugin."""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from . import backend
from .backend import NOT, gather

MINCONTRIB = 0.001959          # spec §6: contributions below this are skipped
# the per-texture fields exposed as parameters (tachyon2mi.api: texture.<name>.<field>)
ROW_FIELDS = ("ambient", "diffuse", "specular", "opacity", "phong", "phong_size", "color")


def _ids(v):
    """(JIT index, AD index) of every component of ``v``: changes when ``v`` is written."""
    if dr.depth_v(v) > 1:
        return tuple((v[k].index, v[k].index_ad) for k in range(len(v)))
    return (v.index, v.index_ad)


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
        get = lambda k, d: float(props.get(k, d)) if (k in props) else d
        color = props.get("color", None) if ("color" in props) else None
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
            metal=np.array([1.0 if props.get("metal", False) else 0.0]) if ("metal" in props) else np.array([0.0]),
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
        def F(a):
            # (backend.column pads a one-row table with an unused row)
            return backend.column(a, np.float32)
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
        # per-texture parameters (tachyon2mi.api): detached base columns, the per-row
        # variables handed out so far, and the JIT/AD ids the table was assembled from
        copy = np.array if backend.scalar() else mi.Float
        self._base = {f: copy(getattr(self, f)) for f in ROW_FIELDS}
        self._host = {f: np.asarray(cols[f], np.float32).ravel().copy() for f in ROW_FIELDS}
        self._rowvars = {f: {} for f in ROW_FIELDS}
        self._created = {f: {} for f in ROW_FIELDS}
        self._assembled = {f: {} for f in ROW_FIELDS}
        self._dirty = set()         # fields written through mark_dirty (ids can be reused)
        self._touched = {}          # field -> rows written at least once (always scattered)
        self.sync_hooks = getattr(self, "sync_hooks", [])

    # ------------------------------------------------- per-texture parameters
    def row_var(self, field: str, row: int):
        """The user-facing variable of one texture's ``field`` (created on first use).

        ``color`` is an ``mi.Color3f``, the others ``mi.Float`` of width 1. The table
        columns the integrator gathers from are *assembled* from these variables
        (:meth:`sync`), so gradients flow from them. They are persistent objects: writing
        them in place (``dr.enable_grad``, ``mi.set_property``) is seen at the next sync.
        """
        if field not in ROW_FIELDS:
            raise KeyError(field)
        row = int(row)
        if not 0 <= row < self.rows:
            raise IndexError(f"texture row {row} out of range (0..{self.rows - 1})")
        vs = self._rowvars[field]
        if row not in vs:
            v = self._host_value(field, row)
            vs[row] = v
            self._created[field][row] = self._assembled[field][row] = _ids(v)
        return vs[row]

    def mark_dirty(self, field: str, row: int = None) -> None:
        """Force re-assembly of ``field`` at the next sync (after a write to ``row``):
        JIT ids of freed variables are reused, so ids alone can miss a write."""
        self._dirty.add(field)
        if row is not None:
            self._touched.setdefault(field, set()).add(int(row))

    def _host_value(self, field, row):
        h = self._host[field]
        if field == "color":
            return mi.Color3f(*[float(x) for x in h[3 * row:3 * row + 3]])
        return mi.Float(float(h[row]))

    def sync(self) -> None:
        """Re-assemble the table columns whose per-texture variables changed (new value
        or gradient tracking switched on/off) since the last assembly. Cheap when nothing
        changed; called by the integrator through :meth:`row` at every render level."""
        for hook in self.sync_hooks:
            hook()
        if backend.scalar():
            return                  # per-texture parameters are a JIT-variant feature
        for f in ROW_FIELDS:
            vs = self._rowvars[f]
            if not vs:
                continue
            rec = self._assembled[f]
            # with gradients on, assemble anew every time: a backward pass clears the
            # edges of the previous assembly (under dr.suspend_grad nothing is enabled)
            if f in self._dirty or any(dr.grad_enabled(v) for v in vs.values()) \
                    or dr.grad_enabled(getattr(self, f)) \
                    or any(_ids(v) != rec.get(r) for r, v in vs.items()):
                self._assemble(f)

    def _assemble(self, f):
        self._dirty.discard(f)
        vs = self._rowvars[f]
        base = self._base[f]
        created = self._created[f]
        # only rows that differ from the base need a scatter
        touched = self._touched.get(f, ())
        rows = sorted(r for r, v in vs.items()
                      if r in touched or _ids(v) != created[r] or dr.grad_enabled(v))
        new = mi.Float(base)
        if not rows:
            mi.set_property(getattr(self, f), new)
            self._assembled[f] = {r: _ids(v) for r, v in vs.items()}
            return
        if f == "color":
            idx = mi.UInt32(np.asarray(rows, np.uint32) * 3)
            for k in range(3):
                vals = dr.concat([mi.Float(vs[r][k]) for r in rows]) if len(rows) > 1 else mi.Float(vs[rows[0]][k])
                dr.scatter(new, vals, idx + k)
        else:
            vals = dr.concat([vs[r] for r in rows]) if len(rows) > 1 else mi.Float(vs[rows[0]])
            dr.scatter(new, vals, mi.UInt32(np.asarray(rows, np.uint32)))
        dr.eval(new)
        mi.set_property(getattr(self, f), new)   # in place: Mitsuba's raw keys stay valid
        self._assembled[f] = {r: _ids(v) for r, v in vs.items()}

    def _raw_changed(self, fields):
        """A raw table column was written (Mitsuba's own keys): it becomes the new base
        and the per-texture variables handed out so far take its values (detached)."""
        for f in fields:
            self._base[f] = mi.Float(dr.detach(getattr(self, f)))
            self._host[f] = np.array(self._base[f], np.float32).ravel()
            self._touched.pop(f, None)
            for r in list(self._rowvars[f]):
                mi.set_property(self._rowvars[f][r], self._host_value(f, r))
                self._created[f][r] = self._assembled[f][r] = _ids(self._rowvars[f][r])

    def row(self, tex: mi.UInt32, active=True):
        """The texture parameters of row ``tex`` (a dict of gathered arrays)."""
        # Dr.Jit traces a symbolic BSDF call for every live instance of the domain, so a
        # render of another scene (a native one) reaches here inside its recording, where
        # assembling would evaluate; this instance's values do not matter to that render
        if not dr.flag(dr.JitFlag.SymbolicScope):
            self.sync()
        g = lambda a: gather(mi.Float, a, tex, active)
        c = mi.Color3f(gather(mi.Float, self.color, tex * 3 + 0, active),
                       gather(mi.Float, self.color, tex * 3 + 1, active),
                       gather(mi.Float, self.color, tex * 3 + 2, active))
        return dict(ambient=g(self.ambient), diffuse=g(self.diffuse), specular=g(self.specular),
                    opacity=g(self.opacity), phong=g(self.phong), phong_size=g(self.phong_size),
                    metal=g(self.metal), r3d=g(self.r3d), outline=g(self.outline),
                    outline_width=g(self.outline_width), color=c)

    def texture_color(self, tex, slot, p_world, opticdist, color, active):
        """Colour of the texture function at ``p_world`` (spec §8); ``color`` is COLOR."""
        c = mi.Color3f(color)
        scalar = backend.scalar()
        for k, fn in self.texfuncs:
            m = active & (slot == k)
            if scalar and not m:
                continue            # one ray: a texture it does not use is not evaluated
            c = dr.select(m, fn.eval(p_world, opticdist, color, m), c)
        return c

    # ------------------------------------------------------- Mitsuba interface
    def _row_at(self, si, active):
        if self.prim_tex is None:
            tex = mi.UInt32(0)
        else:
            base = backend.shape_base(si.shape, self.shape_base, getattr(self, "shape_base_by_name", {}), active)
            tex = gather(mi.UInt32, self.prim_tex, base + si.prim_index, active)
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
        choose_t = NOT(choose_r) & (u < pr + pt)
        choose_d = NOT(choose_r) & NOT(choose_t)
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
        if backend.scalar():
            return                  # numpy tables: nothing to expose
        D, N = mi.ParamFlags.Differentiable, mi.ParamFlags.NonDifferentiable
        for k in ("ambient", "diffuse", "specular", "opacity", "phong", "color"):
            cb.put(k, getattr(self, k), D)
        cb.put("phong_size", self.phong_size, N)
        cb.put("metal", self.metal, N)

    def parameters_changed(self, keys=[]):
        raw = [k for k in keys if k in ROW_FIELDS and not k.startswith("texture.")]
        if raw:
            self._raw_changed(raw)
        self.sync()

    def to_string(self):
        return f"TachyonBSDF[rows={self.rows}]"


mi.register_bsdf("tachyon", lambda props: TachyonBSDF(props))

VARIANT = mi.variant()
