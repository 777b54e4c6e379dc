"""The closest-hit search (spec §7): the nearest accepted surface along a ray.

Owns: :class:`ClosestHit` — how the searches combine: the sphere grid (CPU variants),
the Embree mesh of everything else bounded (proxies refined analytically, the search going
on behind proxies and behind rejected hits: clip planes, ring holes, spec §3.8, §7.2),
the neighbour lists that catch what no proxy face shows, and what no structure holds
(lights' RAD spheres, planes and infinite cylinders, volume boxes).
May not touch: shading, shadows, the image or per-render state; it reads the tables and
never writes them.
Result: ``(found, t, uv, kind, tex, aux, prim)`` — ``prim`` the global mesh primitive id
(the self id of a flat surface's children).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ...compile.geometry import CYL_SELF, K_BOX, K_CYL, K_LIGHT, K_SPHERE
from ..backend import NOT, gather
from .common import FLAT_SELF, MAX_SKIPS, NO_SPHERE, eps, segment


class ClosestHit:
    def __init__(self, tables, prims, clipping, neighbours, grid_walk, analytic, light_sphere_geo, volumes):
        self.t = tables
        self.prims = prims
        self.clipping = clipping
        self.neighbours = neighbours
        self.grid_walk = grid_walk              # SphereGridWalk or None
        self.analytic = analytic
        self.light_sphere_geo = light_sphere_geo
        self.volumes = volumes

    def __call__(self, scene, o, d, self_sph, self_out, active, ray64=None):
        """Nearest accepted hit along (o, d) (spec §7).

        Mesh hits are exact except sphere proxies, which are refined analytically; the
        search goes on behind proxies (a nearer sphere may hide behind the next face)
        and behind rejected hits (clip planes, ring holes; spec §3.8, §7.2)."""
        n = dr.width(d)
        if self.grid_walk is not None:
            t_hit, kind, tex, clip, aux = self.grid_walk.closest(o, d, self_sph, self_out, active)
            prim, uv = dr.zeros(mi.UInt32, n), dr.zeros(mi.Point2f, n)
            found = t_hit < dr.inf
            if not self.grid_walk.grid["alone"]:
                if self.t.get("has_inner", False):
                    # the sphere's inner list: a bond whose far end lies inside it can be
                    # entered through its open end where it meets its other half (VMD's
                    # half-bonds) and show no proxy face to the ray at all; the proxies'
                    # search catches it in the list of the sphere it then stops on
                    t_hit, kind, tex, clip, aux = self.neighbours.first(
                        o, d, aux, found, t_hit, kind, tex, clip, aux, self_sph, self_out, table="in")
                # the rest of the bounded geometry, in the mesh, searched as if alone: bounded
                # by the sphere found, the search could miss a proxy it entered at a face it
                # skipped as coincident with another's (its other faces lie beyond the bound;
                # a VMD bond joint, measured) — the nearer of the two wins; on an exact tie
                # between two of a kind (a ray through the joint of two half-bonds) the one
                # declared last, as in the mesh's own search
                mt, prim, uv, mk, mtex, mclip, maux, mfound = self.mesh(
                    scene, o, d, self_sph, self_out, active, ray64)
                use = mfound & ((mt < t_hit) | ((mt == t_hit) & (mk == kind) & (maux > aux)))
                t_hit = dr.select(use, mt, t_hit)
                kind = dr.select(use, mk, kind)
                tex = dr.select(use, mtex, tex)
                clip = dr.select(use, mclip, clip)
                aux = dr.select(use, maux, aux)
                found = found | use
        else:
            t_hit, prim, uv, kind, tex, clip, aux, found = self.mesh(
                scene, o, d, self_sph, self_out, active, ray64)
        return self.unstructured(o, d, active, self_sph, self_out, t_hit, prim, uv, kind, tex, aux, found)

    def mesh(self, scene, o, d, self_sph, self_out, active, ray64):
        """The nearest hit among the mesh's primitives (proxies refined; see __call__)."""
        n = dr.width(d)
        has_clip = bool(self.clipping)
        has_sph = self.t.get("has_spheres", False)
        has_cyl = self.t.get("has_cyls", False)
        has_box = self.t.get("has_boxes", False)
        starts_on_flat = ((self_sph >> 30) == 3) & (self_sph != NO_SPHERE)
        T = self.t
        P = self.prims
        unclipped, clipped = self.clipping.unclipped, self.clipping.clipped
        has_stop = T.get("has_in_stop", False)
        nb_cyl = T.get("nb_cyl_base", 0)

        def cond(oc, tacc, live, best, prim, uv, kind, tex, clip, aux, it):
            return live

        def body(oc, tacc, live, best, prim, uv, kind, tex, clip, aux, it):
            pi = scene.ray_intersect_preliminary(segment(oc, d, dr.maximum(best - tacc, 0.0)),
                                                 coherent=False, active=live)
            valid = live & pi.is_valid() & (tacc + pi.t < best)
            k, tx, cl, ax, gid = P.lookup(pi, valid)
            t_abs = tacc + pi.t
            p = oc + pi.t * d
            prox = valid & ((k == K_SPHERE) | (k == K_CYL) | (k == K_BOX))
            exact = valid & NOT(prox)
            t_cand = t_abs
            if has_sph or has_cyl or has_box:
                # near root, or the far one where the near one is clipped away (see inside)
                r0, r1 = P.proxy_roots(o, d, k, ax, self_sph, self_out, prox, ray64)
                r0 = unclipped(o, d, r0, cl, prox)
                r1 = unclipped(o, d, r1, cl, prox)
                t_cand = dr.select(prox, dr.minimum(r0, r1), t_cand)
            q = o + t_cand * d
            reject = P.ring_reject(p, k, ax, exact)
            # a ray never meets the flat primitive it leaves (no spawn offset needed)
            reject |= exact & ((gid | FLAT_SELF) == self_sph)
            # ... nor a coplanar neighbour at t ≈ 0 (a BOX face's other triangle): Tachyon
            # ignores hits closer than its EPSILON, float32 needs a relative one
            reject |= exact & starts_on_flat & (t_abs < eps(o))
            if has_clip:
                mc = exact & (cl >= 0)
                reject |= mc & clipped(q, cl, mc)
            # on an exact tie between coincident spheres / cylinders the one declared last
            # wins, as in Tachyon (its object list runs in reverse order)
            tie = prox & (t_cand == best) & (t_cand < dr.inf) & (k == kind) & (ax > aux)
            acc = valid & NOT(reject) & ((t_cand < best) | tie)
            best = dr.select(acc, t_cand, best)
            prim = dr.select(acc, gid, prim)
            uv = dr.select(acc, pi.prim_uv, uv)
            kind = dr.select(acc, k, kind)
            tex = dr.select(acc, tx, tex)
            clip = dr.select(acc, cl, clip)
            aux = dr.select(acc, ax, aux)
            # an accepted exact surface is the nearest thing left; so is an accepted sphere or
            # cylinder whose proxy holds nothing but listed neighbours (tested after the
            # loop); anything else: go on
            done = exact
            if has_stop:
                sc = prox & ((k == K_SPHERE) | (k == K_CYL))
                u = dr.select(k == K_CYL, ax + nb_cyl, ax)
                done = done | (sc & (gather(mi.UInt32, T["in_stop"], u, acc & sc) != 0))
            step = eps(p)
            cont = valid & NOT(acc & done) & (it < MAX_SKIPS)
            oc = dr.select(cont, p + d * step, oc)
            tacc = dr.select(cont, t_abs + step, tacc)
            return oc, tacc, cont, best, prim, uv, kind, tex, clip, aux, it + 1

        best0 = dr.full(mi.Float, dr.inf, n)
        kind0 = dr.zeros(mi.UInt32, n)
        tex0 = dr.zeros(mi.UInt32, n)
        clip0 = dr.full(mi.Int32, -1, n)
        aux0 = dr.zeros(mi.UInt32, n)
        oc0, tacc0, live0 = mi.Point3f(o), dr.zeros(mi.Float, n), mi.Bool(active)
        jump = dr.zeros(mi.Bool, n)
        if T.get("has_jl_jump", False):
            # a ray leaving an opaque sphere outward starts at the edge of its reach (as
            # shadow rays do, see ShadowQuery.jump): what lies before, and every sphere whose
            # proxy it may start in, is in the proxy-overlap list (compiler: jl_jump); the
            # nearest of those is the search's first bound
            te, jump = self.neighbours.reach_exit(o, d, self_sph, self_out, active, table="jl_jump")
            best0, kind0, tex0, clip0, aux0 = self.neighbours.first(
                o, d, self_sph, jump, best0, kind0, tex0, clip0, aux0,
                self_sph, self_out, table="jl")
            near = jump & (best0 < te)           # the nearest surface: nothing to search
            live0 &= NOT(near)
            oc0 = dr.select(jump & NOT(near), o + d * te, oc0)
            tacc0 = dr.select(jump & NOT(near), te, tacc0)
        if self.t.get("has_neighbours", False):
            best0, kind0, tex0, clip0, aux0 = self.neighbours.first(
                o, d, self_sph, active & NOT(jump), best0, kind0, tex0, clip0, aux0)
        state = (oc0, tacc0, live0,
                 best0, dr.zeros(mi.UInt32, n), dr.zeros(mi.Point2f, n),
                 kind0, tex0, clip0, aux0, dr.zeros(mi.UInt32, n))
        state = dr.while_loop(state, cond, body, label="tachyon_closest")
        _, _, _, t_hit, prim, uv, kind, tex, clip, aux, _ = state
        found = t_hit < dr.inf
        if has_stop and T.get("has_inner", False):
            # the search stopped on a sphere / cylinder: a nearer surface can only be one
            # of its listed neighbours
            sc = found & ((kind == K_SPHERE) | (kind == K_CYL))
            u = dr.select(kind == K_CYL, aux + nb_cyl, aux)
            post = sc & (gather(mi.UInt32, T["in_stop"], u, sc) != 0)
            owner = dr.select(kind == K_CYL, aux | CYL_SELF, aux)
            t_hit, kind, tex, clip, aux = self.neighbours.first(
                o, d, owner, post, t_hit, kind, tex, clip, aux, self_sph, self_out, table="in")
        return t_hit, prim, uv, kind, tex, clip, aux, found

    def unstructured(self, o, d, active, self_sph, self_out, t_hit, prim, uv, kind, tex, aux, found):
        """What no search structure holds: lights' RAD spheres, planes, infinite cylinders
        and volume boxes, tested analytically against the nearest hit so far."""
        clip = dr.full(mi.Int32, -1, dr.width(d))
        # lights' RAD spheres: few, tested analytically (a Mitsuba sphere shape costs every
        # traversal that passes near it, and a shadow ray, which ends at the light's centre
        # inside its sphere, would meet it once more)
        for j, (lc, lr) in enumerate(self.light_sphere_geo):
            f = o - lc
            b = -dr.dot(f, d)
            disc = lr * lr - dr.squared_norm(f + b * d)
            tl = b - dr.sqrt(dr.maximum(disc, 0.0))
            # not seen from inside (as in Tachyon: its light spheres are drawn from outside)
            ok = active & (disc > 0) & (dr.squared_norm(f) >= lr * lr) & (tl > 0) & (tl < t_hit)
            t_hit = dr.select(ok, tl, t_hit)
            kind = dr.select(ok, mi.UInt32(K_LIGHT), kind)
            tex = dr.select(ok, mi.UInt32(0), tex)
            aux = dr.select(ok, mi.UInt32(j), aux)
            found = found | ok
        # analytic planes and infinite cylinders (exact horizons, spec §7.2)
        if self.analytic:
            ta, ia = self.analytic.nearest(o, d, t_hit, active, self_sph, self_out)
            use_a, t_hit, kind, tex, clip = self.analytic.take(ta, ia, active, t_hit, kind, tex, clip)
            found = found | use_a
        # SCALARVOL boxes: analytic slabs (spec §9.2); kinds 200 + i
        for i, vm in enumerate(self.volumes):
            clipped = None
            if vm.clip >= 0 and self.clipping:
                group = dr.full(mi.Int32, vm.clip, dr.width(d))
                clipped = lambda p, m, group=group: self.clipping.clipped(p, group, m)  # noqa: E731
            vh, vt = vm.first_hit(o, d, active, clipped=clipped)
            use = active & vh & (vt < t_hit)
            found = found | use
            t_hit = dr.select(use, vt, t_hit)
            kind = dr.select(use, mi.UInt32(200 + i), kind)
        return found & active, t_hit, uv, kind, tex, aux, prim
