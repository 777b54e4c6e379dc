"""The registered sensor ``tachyon_camera``: Tachyon's camera where Mitsuba has no built-in.

Mitsuba 3.9 has no sensor for Tachyon's latitude/longitude FISHEYE, for non-square pixels
(ASPECTRATIO ≠ 1), for an off-centre FRUSTUM window, for PERSPECTIVE_DOF's rectangular lens
with Tachyon's half-pixel lattice, or for an orthographic window off its centre. This
sensor draws all of them from one description (spec §5): a frame (``to_world``, the same
left-handed convention as the built-in sensors of :mod:`.camera`: local −x is Tachyon's
image-right UPDIR × VIEWDIR, local y its up, local z its view), a window ``left right
bottom top`` (at distance 1 for the perspective kinds, in radians for the fisheye, in
world units for the orthographic one) and a projection.

Film position (u, v) ∈ [0, 1]² (v from the top row) maps to Tachyon's image-plane
coordinates with the half-pixel shift of its integer sample lattice:
``sx = l + dx/2 + (r − l)·u``, ``sy = t + dy/2 − (t − b)·v`` (dx, dy: one pixel), so that a
pixel's centre is exactly Tachyon's lattice point of that pixel. Directions:

* perspective: normalize(view + sx·right + sy·up);
* fisheye: cos sy·(cos sx·view + sin sx·right) + sin sy·up;
* orthographic: origin centre + sx·right + sy·up, direction view;
* perspective_dof: from a point of the rectangular lens (``lens_x`` × ``lens_y`` world
  units, uniform) through the point of the focal plane at ``focus_distance`` (Tachyon: 1).

``sample_direction`` inverts each mapping (world point -> film position and importance),
which Mitsuba's projective integrators use for primary-visibility edges. The importance
is the film's density per solid angle (per area for the orthographic kind) divided by
the squared distance, as Mitsuba's own perspective sensor reports it. The pinhole kind
also gives ``projection_transform()`` (local -> film), which Mitsuba's projective
integrators need for gradients of positions (docs/native-sensors.md). RGB variants
(the sensor reports no wavelengths).
"""
from __future__ import annotations

SENSOR_NAME = "tachyon_camera"
PROJECTIONS = ("perspective", "orthographic", "fisheye", "perspective_dof")
_registered = {}


def _class():
    import drjit as dr
    import mitsuba as mi

    class TachyonCamera(mi.Sensor):
        def __init__(self, props):
            mi.Sensor.__init__(self, props)
            proj = str(props.get("projection", "perspective"))
            if proj not in PROJECTIONS:
                raise ValueError(f"tachyon_camera: projection {proj!r} is not one of {', '.join(PROJECTIONS)}")
            self.projection = proj
            g = lambda n, d: float(props.get(n, d))
            self.window = [g("left", -0.5), g("right", 0.5), g("bottom", -0.5), g("top", 0.5)]
            self.lens = [g("lens_x", 0.0), g("lens_y", 0.0)]
            # the same, as parameters (``camera.zoom`` of ts.params rewrites them)
            self.m_window, self.m_lens = mi.Float(self.window), mi.Float(self.lens)
            self.focus = g("focus_distance", 1.0)
            self.far_clip = g("far_clip", 1e7)
            self.m_needs_sample_3 = proj == "perspective_dof"
            self._setup()

        def _setup(self):
            W, H = (int(x) for x in self.film().size())
            l, r, b, t = self.window
            dx, dy = (r - l) / W, (t - b) / H
            # sx = x0 + xs·u, sy = y0 + ys·v (half-pixel lattice shift, v from the top)
            self.x0, self.xs = l + dx / 2, r - l
            self.y0, self.ys = t + dy / 2, -(t - b)
            self.area = abs((r - l) * (t - b))

        # ---------------------------------------------------------------- rays
        def _local(self, u, v, aperture):
            """Local origin and unit direction of the ray through film point (u, v)."""
            sx = self.x0 + self.xs * u
            sy = self.y0 + self.ys * v
            zero = dr.zeros(mi.Float, dr.width(sx))
            p = self.projection
            if p == "orthographic":
                return mi.Point3f(-sx, sy, zero), mi.Vector3f(zero, zero, zero + 1.0)
            if p == "fisheye":
                cp, sp = dr.cos(sy), dr.sin(sy)
                ct, st = dr.cos(sx), dr.sin(sx)
                return mi.Point3f(zero), mi.Vector3f(-cp * st, sp, cp * ct)
            if p == "perspective_dof":
                a = mi.Point3f(-(aperture.x - 0.5) * self.lens[0], (aperture.y - 0.5) * self.lens[1], zero)
                target = mi.Point3f(-sx * self.focus, sy * self.focus, zero + self.focus)
                return a, dr.normalize(mi.Vector3f(target - a))
            return mi.Point3f(zero), dr.normalize(mi.Vector3f(-sx, sy, zero + 1.0))

        def sample_ray(self, time, sample1, sample2, sample3, active=True):
            o, d = self._local(sample2.x, sample2.y, sample3)
            tw = self.world_transform()
            ray = mi.Ray3f(tw @ o, dr.normalize(tw @ d), self.far_clip, time, dr.zeros(mi.Color0f))
            return ray, mi.Color3f(1.0)

        def sample_ray_differential(self, time, sample1, sample2, sample3, active=True):
            ray, w = self.sample_ray(time, sample1, sample2, sample3, active)
            return mi.RayDifferential3f(ray), w

        # ------------------------------------------------- world point -> film
        def sample_direction(self, it, sample, active=True):
            tw = self.world_transform()
            q = tw.inverse() @ it.p
            p = self.projection
            ds = dr.zeros(mi.DirectionSample3f)
            if p == "orthographic":
                sx, sy = -q.x, q.y
                valid = q.z > 0
                origin = tw @ mi.Point3f(q.x, q.y, 0.0)
                dist = q.z
                weight = 1.0 / self.area
                pdf = 1.0
            else:
                a = mi.Point3f(0.0)
                if p == "perspective_dof":
                    a = mi.Point3f(-(sample.x - 0.5) * self.lens[0], (sample.y - 0.5) * self.lens[1], 0.0)
                rel = mi.Vector3f(q - a)
                dist = dr.norm(rel)
                d = rel / dist
                if p == "fisheye":
                    sx = dr.atan2(-d.x, d.z)
                    sy = dr.asin(dr.clip(d.y, -1.0, 1.0))
                    valid = dist > 0
                    dens = 1.0 / (self.area * dr.maximum(dr.cos(sy), 1e-12))
                else:
                    valid = d.z > 0
                    f = self.focus if p == "perspective_dof" else 1.0
                    hit = a + d * (f / d.z)
                    sx, sy = -hit.x / f, hit.y / f
                    dens = 1.0 / (self.area * d.z * d.z * d.z)
                origin = tw @ a
                weight = dens / (dist * dist)
                pdf = 1.0
                if p == "perspective_dof":
                    lens_area = max(self.lens[0] * self.lens[1], 1e-30)
                    pdf = dist * dist / (lens_area * dr.maximum(d.z, 1e-12))
            u = (sx - self.x0) / self.xs
            v = (sy - self.y0) / self.ys
            valid &= (u >= 0) & (u <= 1) & (v >= 0) & (v <= 1) & active
            size = self.film().size()
            ds.uv = mi.Point2f(u * size.x, v * size.y)
            ds.p = origin
            ds.d = dr.normalize(mi.Vector3f(origin - it.p))
            ds.dist = dist
            ds.n = dr.normalize(tw @ mi.Vector3f(0.0, 0.0, 1.0))
            ds.pdf = dr.select(valid, pdf, 0.0)
            return ds, dr.select(valid, mi.Color3f(weight), mi.Color3f(0.0))

        def projection_transform(self):
            """Local camera space -> film (u, v) for the pinhole kind: Mitsuba's projective
            integrators take the primary-visibility Jacobian through it (perspective only:
            the fisheye's mapping is not projective, the others have no single centre)."""
            if self.projection != "perspective":
                raise RuntimeError(f"tachyon_camera: a {self.projection} projection has no projective "
                                   "transform (Mitsuba's projective integrators need a pinhole camera)")
            m = mi.ScalarMatrix4f([[-1.0 / self.xs, 0.0, -self.x0 / self.xs, 0.0],
                                   [0.0, 1.0 / self.ys, -self.y0 / self.ys, 0.0],
                                   [0.0, 0.0, 0.0, 1.0],
                                   [0.0, 0.0, 1.0, 0.0]])
            return mi.ProjectiveTransform4f(m)

        def pdf_direction(self, it, ds, active=True):
            return ds.pdf

        def eval(self, si, active=True):
            return mi.Color3f(0.0)

        def sample_wavelengths(self, si, sample, active=True):
            return mi.Color0f(), mi.Color3f(1.0)

        def bbox(self):
            return mi.ScalarBoundingBox3f()          # sensors do not bound the scene

        def traverse(self, cb):
            cb.put("to_world", self.m_to_world, mi.ParamFlags.NonDifferentiable)
            cb.put("window", self.m_window, mi.ParamFlags.NonDifferentiable)    # left right bottom top
            cb.put("lens", self.m_lens, mi.ParamFlags.NonDifferentiable)        # lens_x lens_y

        def parameters_changed(self, keys):
            # the window and lens are baked into the ray code as constants (Python floats)
            self.window = [float(x) for x in self.m_window]
            self.lens = [float(x) for x in self.m_lens]
            self._setup()

        def to_string(self):
            # Mitsuba's projective integrators accept a sensor whose name starts with
            # "PerspectiveCamera" (any pinhole camera with projection_transform()); the
            # pinhole kind of this sensor is one, so it says so
            head = "PerspectiveCamera" if self.projection == "perspective" else "TachyonCamera"
            return f"{head}[tachyon_camera, projection={self.projection}, window={self.window}]"

    return TachyonCamera


def register() -> None:
    """Register ``tachyon_camera`` for the active Mitsuba variant (idempotent)."""
    import mitsuba as mi
    from ..render import registration_variant
    v = registration_variant()
    if v in _registered:
        return
    cls = _class()
    mi.register_sensor(SENSOR_NAME, lambda props: cls(props))
    _registered[v] = cls
