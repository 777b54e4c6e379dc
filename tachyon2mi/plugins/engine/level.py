"""One level of Tachyon's ray tree (spec §6.1), shaded as one wavefront: closest hit, the
hit's colour (texture, lights, outline, transparency modes, fog), what it adds to its
pixel, and the mirror / straight-through children it spawns.

Owns: :class:`WavefrontLevel` — the shading formula of a hit, SHADER_MODE LOWEST/LOW
short cuts, the RAYDEPTH truncation rule, the transparency budget, the weight cutoff that
prunes the tree, and the children's state (in double; the float32 rays are rounded from
it). A ray's state is the tuple ``RAY_FIELDS`` names.
May not touch: how a level is scheduled, compacted or evaluated (the scheduler's, in
:mod:`.wavefront` / :mod:`.scalar_path`), nor how hits and shadows are found (it asks
:class:`~.closest_hit.ClosestHit` and, through :class:`~.lights.Lights`, the shadow query).
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi

from ...compile.geometry import CYL_SELF, K_BOX, K_CYL, K_LIGHT, K_RING, K_SPHERE, K_STRI, K_TRI, K_VCSTRI, OPAQUE
from .. import backend
from ..backend import NOT, gather
from ..tachyon_bsdf import MINCONTRIB
from .common import ANALYTIC_SELF, FLAT_SELF, NO_SPHERE, eps, v3

# a ray's state, field by field (fields 1, 2 are rounded from 8, 9 where a level reads them)
RAY_FIELDS = ("weight", "o", "d", "depth", "trans_budget", "optic", "self_id", "self_out",
              "o64", "d64", "pixel")


class WavefrontLevel:
    def __init__(self, *, closest, geometry, lights, backdrop, bsdf, tables, settings, cam,
                 light_spheres, volumes, origin, weight_cutoff):
        self.closest = closest
        self.geometry = geometry
        self.lights = lights
        self.backdrop = backdrop
        self.bsdf = bsdf
        self.t = tables
        self.settings = settings
        self.cam = cam
        self.light_spheres = light_spheres
        self.volumes = volumes
        self.weight_cutoff = weight_cutoff
        # the local frame follows the camera: its origin is opaque (a camera path reuses
        # the kernels)
        op64 = lambda x: dr.opaque(mi.Float64, float(x))
        self.origin64 = mi.Vector3d(op64(origin[0]), op64(origin[1]), op64(origin[2]))

    def __call__(self, scene, rays, primary, out, index, seed, lane=0):
        """Shade one wavefront ``rays`` (a ``RAY_FIELDS`` tuple) into ``out`` (an
        :class:`~.wavefront.ImageAdds`); returns the children as a list of (mask, state),
        or None where the shader mode spawns none. ``index``, ``seed``, ``lane``: the level's
        number, the render's seed and (scalar variant) the camera ray's, for the AO streams."""
        w, o, d, depth, tc, optic, ssph, sout, o64, d64, pix = rays
        S = self.settings
        n = dr.width(d)
        active = dr.full(mi.Bool, True, n)
        found, t, uv, kind, tex, aux, prim = self.closest(scene, o, d, ssph, sout, active, (o64, d64))
        miss = NOT(found)
        # alpha: the share of a pixel's primary rays that hit something
        out.count(found, pix, primary)
        L = dr.zeros(mi.Color3f, n)

        mode = S.shader_mode
        if mode == "lowest":
            L = dr.select(found, mi.Color3f(1.0), mi.Color3f(0.0))
            out.add(pix, w * L, active)
            return None

        B = self.backdrop
        bg = B.background_of(o, d)
        fog_on = S.fog.mode != "off"
        miss_col = B.miss_color(bg)
        L = dr.select(miss, miss_col, L)

        hit = found
        t64 = self.geometry.refine_t(o64, d64, t, kind, aux, hit)
        p, N, Ng, out_n, p64, N64 = self.geometry.at(o64 + t64 * d64, d, uv, kind, aux, hit)
        my_sph = dr.select(kind == K_SPHERE, aux,
                           dr.select(kind == K_CYL, aux | CYL_SELF, mi.UInt32(NO_SPHERE)))
        is_analytic = (kind >= 100) & (kind < 200)
        my_sph = dr.select(is_analytic, (kind - 100) | ANALYTIC_SELF, my_sph)
        is_flat = (kind == K_TRI) | (kind == K_STRI) | (kind == K_VCSTRI) | (kind == K_BOX) | (kind == K_RING)
        my_sph = dr.select(hit & is_flat, prim | FLAT_SELF, my_sph)
        row = self.bsdf.row(tex, hit)
        is_light = hit & (kind == K_LIGHT)
        if self.light_spheres:
            lcol = gather(mi.Color3f, self.t["light_sphere_color"], aux, is_light)
            L = dr.select(is_light, lcol, L)
        surf = hit & NOT(is_light)
        is_vol = hit & (kind >= 200)
        vcol = dr.zeros(mi.Color3f, n)
        vsum = dr.zeros(mi.Float, n)
        if self.volumes:
            surf &= NOT(is_vol)
            for i, vm in enumerate(self.volumes):
                m = is_vol & (kind == 200 + i)
                _, _, col, sm = vm.shade(o, d, m)
                vcol = dr.select(m, col, vcol)
                vsum = dr.select(m, sm, vsum)

        # texture colour (spec §8); VCSTRI colours replace it
        slot = gather(mi.UInt32, self.t["slot"], tex, surf)
        C = self.bsdf.texture_color(tex, slot, p64 + self.origin64,
                                    optic + t, row["color"], surf)
        if self.t.get("has_vcstri", False):
            mv = surf & (kind == K_VCSTRI)
            c0 = gather(mi.Color3f, self.t["tri_c"], aux * 3 + 0, mv)
            c1 = gather(mi.Color3f, self.t["tri_c"], aux * 3 + 1, mv)
            c2 = gather(mi.Color3f, self.t["tri_c"], aux * 3 + 2, mv)
            C = dr.select(mv, c0 * (1.0 - uv.x - uv.y) + c1 * uv.x + c2 * uv.y, C)

        if mode == "low":
            L = dr.select(surf, C, L)
            out.add(pix, w * L, active)
            return None

        opac = row["opacity"]
        skip = surf & (opac < 1.0) & (tc < 1)        # transparency budget spent: pass through
        shade = surf & NOT(skip)

        state = dr.opaque(mi.UInt64, (0x2545F4914F6CDD1D + 65537 * index + 1000003 * seed) % 2 ** 64)
        rng = backend.rng(n, state, lane if backend.scalar() else 0)
        # opaque spheres and cylinders are found through proxies and exclude themselves
        # analytically, so rays leaving them need no offset (an offset perturbs deep mirror
        # chains far more than float32 rounding); Mitsuba's own sphere shapes keep one
        exact_self = (my_sph != NO_SPHERE) & (row["opacity"] >= OPAQUE)
        exact_self |= is_analytic | is_flat
        D, Ph = self.lights.direct(scene, p, N, Ng, d, C, row, my_sph, out_n, shade, rng, exact_self)
        ndd = dr.dot(N, d)
        o_fac = mi.Float(1.0)
        if self.t.get("has_outline", False):
            q = 1.0 - ndd * ndd
            edge = 1.0 - dr.power(dr.maximum(q, 0.0), (1.0 - row["outline_width"]) * 32.0)
            o_fac = dr.select(row["outline"] > 0, (1.0 - row["outline"]) + edge * row["outline"], 1.0)
        c_loc = C * (row["diffuse"] * o_fac * D + row["ambient"]) + Ph

        ks = row["specular"]
        want_r = shade & (ks > MINCONTRIB)
        want_t = shade & (opac < 1.0 - MINCONTRIB)
        alpha = opac
        r3d = S.trans_raster3d
        if r3d or self.t.get("has_r3d", False):
            a3 = 0.25 * dr.square(1.0 + dr.cos(math.pi * (1.0 - opac) * ndd))
            use = (row["r3d"] > 0.5) if not r3d else mi.Bool(True)
            alpha = dr.select(use, a3, opac)
        vmd = dr.select(want_t, alpha, 1.0) if S.trans_vmd else mi.Float(1.0)

        # fog for this segment (spec §6.7): local + children are blended with the fog colour
        f = mi.Float(1.0)
        if fog_on:
            r = t
            if S.fog_vmd:
                r = dr.select(primary, t * dr.dot(d, v3(self.cam.view)), t)
            f = B.fog_factor(r)
            L = dr.select(shade | is_vol, (1.0 - f) * B.fog_color, L)
        L = dr.select(shade, L + f * vmd * c_loc, L)
        if self.volumes:
            # the march's colour, then what is behind with weight 1 - sum (spec §9.2)
            L = dr.select(is_vol, L + f * vcol, L)

        last = depth <= 1
        w_r = f * vmd * ks
        w_t = f * (1.0 - alpha)
        w_t = dr.select(skip, 1.0, w_t)
        do_t = want_t | skip
        if self.volumes:
            do_t = do_t | (is_vol & (vsum < 1.0))
            w_t = dr.select(is_vol, f * (1.0 - vsum), w_t)
        # truncated branches return the unscaled background (spec §6.1) — of the ray that
        # hit this surface, not of the child it would have spawned (checked with tachyon-nox
        # on gradient backgrounds)
        trunc = dr.zeros(mi.Color3f, n)
        bg_in = bg
        trunc = dr.select(want_r & last, trunc + f * vmd * bg_in, trunc)
        wt_trunc = dr.select(skip, 1.0, f)
        trunc = dr.select(do_t & last, trunc + wt_trunc * bg_in, trunc)
        L = L + trunc
        out.add(pix, w * L, active)

        # children
        cut = self.weight_cutoff
        # (a ray's weight is one number: every factor of it is grey, spec §6.1)
        spawn_r = want_r & NOT(last) & (w * w_r >= cut)
        spawn_t = do_t & NOT(last) & (w * w_t >= cut)
        e = mi.Float64(dr.select(exact_self, 0.0, eps(p)))
        Ng64 = mi.Vector3d(Ng)
        # children in double (the float32 rays for the BVH are rounded from them)
        R64 = d64 - 2.0 * dr.dot(d64, N64) * N64
        o_r64 = p64 + Ng64 * e
        o_t64 = p64 - Ng64 * e
        if self.volumes:
            o_t64 = dr.select(is_vol, p64 + d64 * e, o_t64)
        branches = ((spawn_r, o_r64, R64, w * w_r, tc), (spawn_t, o_t64, d64, w * w_t, tc - 1))
        return [(m, (ww, mi.Point3f(oo), mi.Vector3f(dd), depth - 1, tcc, optic + t, my_sph,
                     dr.dot(out_n, mi.Vector3f(dd)) > 0, oo, dd, pix))
                for m, oo, dd, ww, tcc in branches]
