"""Shadow queries (spec §6.1, §6.5): is a light visible from a point, and through how much
transparent filtering?

Owns: :class:`ShadowQuery` — the search for every surface between a point and a light
(opaque hits block, transparent ones multiply by 1 − opacity at every crossing, each
crossing counted once; ring holes, clip planes and the surface the ray leaves pass), the
sphere grid's share of it, the jump past a sphere's own proxy (``in_jump`` lists), and the
use of the shadow core's any-hit query where :class:`~.core_gate.ShadowCoreGate` allows it
this render.
May not touch: the closest-hit search, lights, shading or the image. Light spheres are not
in the Mitsuba scene and are ignored here.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ...compile.geometry import K_BOX, K_CYL, K_LIGHT, K_SPHERE, OPAQUE
from ..backend import NOT, gather
from .common import FLAT_SELF, MAX_SKIPS, NO_SPHERE, eps, segment


class ShadowQuery:
    def __init__(self, tables, bsdf, settings, prims, clipping, analytic, neighbours, grid_walk,
                 volumes, core_gate):
        self.t = tables
        self.bsdf = bsdf
        self.settings = settings
        self.prims = prims
        self.clipping = clipping
        self.analytic = analytic
        self.neighbours = neighbours
        self.grid_walk = grid_walk              # SphereGridWalk or None
        self.volumes = volumes
        self.core_gate = core_gate

    def trace(self, scene, p, Ng, L, dist, self_sph, self_out, active, exact_self=False):
        """(visible, filter) for a shadow ray from p toward a light (spec §6.1, §6.5):
        opaque hits block, transparent ones multiply by (1 - opacity) at every crossing,
        light spheres are ignored (they are not in the Mitsuba scene)."""
        n = dr.width(p)
        filtering = bool(self.settings.shadow_filter)
        side = dr.sign(dr.dot(Ng, L))
        # a shadow ray leaving a sphere starts a spawn offset off it all the same: a sphere
        # that is an exact Mitsuba shape (big or transparent ones) would meet it again at
        # t ≈ 0 about half the time, one more traversal (820spheres: 1.44 → 1.12 traversals
        # per shadow ray); proxied spheres mostly jump past their proxy anyway
        on_sphere = ((self_sph >> 30) == 0) & (self_sph != NO_SPHERE)
        o0 = p + Ng * (side * dr.select(exact_self & NOT(on_sphere), 0.0, eps(p)))
        opac = self.bsdf.opacity
        has_clip = bool(self.clipping)
        has_sph = self.t.get("has_spheres", False)
        has_cyl = self.t.get("has_cyls", False)
        has_box = self.t.get("has_boxes", False)
        starts_on_flat = ((self_sph >> 30) == 3) & (self_sph != NO_SPHERE)
        P, A = self.prims, self.analytic
        unclipped, clipped = self.clipping.unclipped, self.clipping.clipped
        grid = self.grid_walk is not None
        alone = grid and self.grid_walk.grid["alone"]   # nothing but spheres in bounded geometry
        if grid:
            # the spheres through their grid; what remains for the loop below is the mesh's
            # (none where spheres are alone) and the analytic surfaces
            g_blocked, g_atten = self.grid_walk.shadow(p, L, dist, self_sph, self_out, active, filtering)
            if alone and not (A or self.volumes):
                return active & NOT(g_blocked), g_atten
            has_sph = False

        def cond(o, tacc, atten, blocked, live, it, last_k, last_ax, last_root):
            return live

        def body(o, tacc, atten, blocked, live, it, last_k, last_ax, last_root):
            if alone:                    # (the Mitsuba scene holds no shapes)
                valid = dr.zeros(mi.Bool, n)
                t = dr.full(mi.Float, dr.inf, n)
                k, tx = dr.full(mi.UInt32, K_LIGHT, n), dr.zeros(mi.UInt32, n)
                cl, ax, gid = dr.full(mi.Int32, -1, n), dr.zeros(mi.UInt32, n), dr.zeros(mi.UInt32, n)
            else:
                pi = scene.ray_intersect_preliminary(segment(o, L, dr.maximum(dist - tacc, 0.0)),
                                                     coherent=False, active=live)
                valid = live & pi.is_valid()
                t = dr.select(valid, pi.t, dr.inf)
                k, tx, cl, ax, gid = P.lookup(pi, valid)
            flat_k = (k != K_SPHERE) & (k != K_CYL) & (k != K_BOX)
            own_flat = valid & ((gid | FLAT_SELF) == self_sph) & flat_k
            # coplanar neighbours at t ≈ 0 (see ClosestHit.mesh)
            own_flat |= valid & flat_k & starts_on_flat & (tacc + t < eps(p))
            if A:
                ta, ia = A.nearest(o, L, dr.minimum(t, dist - tacc), live, self_sph, self_out)
                use_a, t, k, tx, cl = A.take(ta, ia, live, t, k, tx, cl)
                valid = valid | use_a
            valid &= tacc + t < dist
            q = o + t * L
            prox = valid & ((k == K_SPHERE) | (k == K_CYL) | (k == K_BOX))
            real = valid & NOT(prox)
            prox_open = dr.zeros(mi.Bool, n)
            if has_sph or has_cyl or has_box:
                # a proxy face: does the ray really cross this sphere / cylinder before the
                # light, and is some crossing not clipped away?
                r0, r1 = P.proxy_roots(p, L, k, ax, self_sph, self_out, prox)
                real |= prox & (dr.minimum(r0, r1) < dist)
                u0 = unclipped(p, L, r0, cl, prox)
                u1 = unclipped(p, L, r1, cl, prox)
                prox_open = prox & NOT(dr.minimum(u0, u1) < dist)
                q = dr.select(prox, p + dr.minimum(r0, r1) * L, q)
                # which crossing this face stands for; a grazing ray's next search can meet
                # the same surface again a step on (Mitsuba's sphere, measured on transtest:
                # one exit counted three times), and a crossing filters once
                root = dr.select(dr.abs(tacc + t - r1) < dr.abs(tacc + t - r0), mi.UInt32(1), mi.UInt32(0))
                again = prox & (k == last_k) & (ax == last_ax) & (root == last_root)
                real &= NOT(again)
                seen = prox & real
                last_k = dr.select(seen, k, last_k)
                last_ax = dr.select(seen, ax, last_ax)
                last_root = dr.select(seen, root, last_root)
            op = gather(mi.Float, opac, tx, real)
            hole = P.ring_reject(q, k, ax, real & (k < 100))
            clip_out = dr.zeros(mi.Bool, n)
            if has_clip:
                clip_out = real & NOT(prox) & (cl >= 0) & clipped(q, cl, real & NOT(prox) & (cl >= 0))
                clip_out |= real & prox_open
            passing = hole | (own_flat & (k < 100))
            opaque = real & NOT(passing) & (op >= OPAQUE)
            blocked = blocked | (opaque & NOT(clip_out))
            if filtering:
                # a volume box blocks all direct light behind it (spec §9.2)
                for vm in self.volumes:
                    blocked = blocked | (live & vm.shadow_blocked(o, L, dist - tacc, live))
            transp = real & NOT(passing) & (op < OPAQUE)
            if filtering:
                # the opacity test comes before the clip test (spec §3.8 quirk)
                atten = dr.select(transp, atten * (1.0 - op), atten)
                if self.t.get("has_dup_filter", False):
                    # identical transparent copies dropped by the compiler filter here too
                    mt = transp & (k < 100)
                    atten = dr.select(mt, atten * gather(mi.Float, self.t["dup_filter"], gid, mt), atten)
            pf = o + t * L
            step = eps(pf)
            live = valid & NOT(blocked) & (it < 4 * MAX_SKIPS)
            o = dr.select(live, pf + L * step, o)
            tacc = dr.select(live, tacc + t + step, tacc)
            return o, tacc, atten, blocked, live, it + 1, last_k, last_ax, last_root

        tacc0 = dr.zeros(mi.Float, n)
        blocked0 = g_blocked if grid else dr.zeros(mi.Bool, n)
        gate = self.core_gate
        if gate.now:
            # a ray that passes a point inside an opaque solid is blocked (compile/shadow_core):
            # one any-hit query instead of the face-by-face search; only from origins within
            # twice the extent the core's margins were made for (a plane's point near the
            # horizon, 10⁵ away, rounds by more than they allow)
            near = active & NOT(blocked0) & (dr.max(dr.abs(o0)) <= gate.reach)
            blocked0 = blocked0 | (near & gate.scene.ray_test(segment(o0, L, dist * (1.0 - 1e-5)), near))
        search = active & NOT(blocked0)
        if self.t.get("has_in_jump", False) and not self.volumes:
            o0, tacc0, jumped = self.jump(p, L, dist, self_sph, self_out, search, o0)
            blocked0 |= jumped
        none = dr.full(mi.UInt32, 0xFFFFFFFF, n)
        state = (mi.Point3f(o0), tacc0, g_atten if grid else dr.full(mi.Float, 1.0, n), blocked0,
                 search & NOT(blocked0), dr.zeros(mi.UInt32, n), none, none, none)
        _, _, atten, blocked, *_ = dr.while_loop(state, cond, body, label="tachyon_shadow")
        return active & NOT(blocked), atten

    def jump(self, p, L, dist, self_sph, self_out, active, o0):
        """Start a shadow ray that leaves an opaque sphere A outward at the edge of A's reach
        (its proxy's bounding sphere) instead of on A: the first traversal would only find
        A's own proxy face. Every surface the skipped segment can meet is in A's inner list
        (compiler: ``in_jump``), tested here analytically (all of them cast shadows), and no
        plane or infinite cylinder may cross it (else the ray starts on A as usual).
        Returns (origin, distance travelled, blocked)."""
        te, jump = self.neighbours.reach_exit(p, L, self_sph, self_out, active)
        jump &= te < dist
        if self.analytic:
            ta, ia = self.analytic.nearest(p, L, te, jump, self_sph, self_out)
            jump &= ia < 0
        # A's listed neighbours over (0, te): the nearest root that is not clipped away
        t_hit, _, _, _, _ = self.neighbours.first(
            p, L, self_sph, jump, te, dr.zeros(mi.UInt32, dr.width(p)), dr.zeros(mi.UInt32, dr.width(p)),
            dr.full(mi.Int32, -1, dr.width(p)), dr.zeros(mi.UInt32, dr.width(p)),
            self_sph, self_out, table="in", both_roots=True)
        blocked = jump & (t_hit < te)
        o = dr.select(jump & NOT(blocked), p + L * te, o0)
        return o, dr.select(jump, te, 0.0), blocked
