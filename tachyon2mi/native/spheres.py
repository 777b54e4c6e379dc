"""Many spheres as genuine Mitsuba shapes: which representation, and the scene scale it needs.

This module owns one decision of the native Mitsuba target: how SPHERE statements become
shapes that Mitsuba's own integrators (``path``, ``prb``, ``direct_projective``, ...) can
trace, exactly and fast.  Measured basis (``python -m tachyon2mi.bench.native_spheres``,
tables in ``docs/native-spheres.md``; Mitsuba 3.9.1, Dr.Jit 1.5, ``llvm_ad_rgb``):

* A built-in ``sphere`` per sphere is exact everywhere (its Embree callback solves the
  quadratic in float64) and handles rays that start inside (transparent spheres), but each is
  a separate shape: an N-way dispatch per ray, seconds per render from 10^4 on.
* One ``ellipsoids`` shape is fast but inexact unless the radius is 1 in world units: its
  closest-approach step (``src/shapes/ellipsoids.cpp``, v3.9.1) divides by ``|d|`` where
  ``|d|^2`` is meant, ``d`` having length ``1/s`` in unit-sphere space, and no choice of
  ``extent``, scale or quaternion changes that; even at radius 1 its float32 arithmetic
  leaves ~1.5e-3 r at 10^4 radii; it culls back faces with no option to turn that off.
* One ``linearcurve`` shape whose segments are spheres -- two control points ``L = 1e-5 r``
  apart, so each segment is a capsule within ``L/2`` of the sphere -- is traced by Embree's
  own round-curve intersector: within 1e-3 r up to 10^4 radii away for every radius from
  1 to 10^5 scene units at once, at the speed and memory of ``ellipsoids``.  Below radius ~1
  (absolute) it loses hits (measured; the cause is inside Embree), hence the rescaling
  below.  It culls back faces too (Mitsuba's documentation says so), and it is built from
  control-point buffers (``mi.traverse``) rather than a text file, so its entry is a loaded
  ``mi.Shape``, not a dict (:func:`write_curve_file` writes the file an XML export needs).

Selection rule (per sphere, in the caller's -- possibly rescaled -- world units):

1. fewer than :data:`FEW` spheres in the call -> every sphere a built-in ``sphere``;
2. ``opaque=False`` -> built-in ``sphere`` (curves and ellipsoids miss rays starting inside);
3. radius in ``[CURVE_MIN_RADIUS, CURVE_MAX_RADIUS]`` and the smallest coordinate of the
   centre within ``MAX_OFFSET_RADII`` radii of the world origin (so that a segment of at
   least 2 float32 ulps stays within 5e-4 r) -> the one ``linearcurve`` shape;
4. otherwise a built-in ``sphere``.

Rule 3 needs radii >= 1: rescale the WHOLE scene by ``k = scene_scale(radii)`` (a power of
two that brings the smallest opaque radius into [8, 16)) and pass the rescaled
centres and radii.  How the caller applies ``k`` to the rest of the scene so that the image
stays the same:

* every position and length x k: shape centres/vertices/radii, cylinder ends, rectangle and
  disk sizes, light positions, camera origin (``to_world`` translation), orthographic
  extents, ``thinlens`` ``focus_distance`` and ``aperture_radius``, world-space texture
  scales; directions, ``fov`` and up vectors unchanged;
* ``point``/``spot`` intensity x k^2 (Mitsuba's 1/d^2 fall-off); ``directional`` irradiance,
  area-emitter radiance and ``constant``/``envmap`` radiance unchanged;
* media: ``sigma_t`` x 1/k (grid ``to_world`` scaled like any position);
* ray lengths reported by Mitsuba (``si.t``) are k times the original; a gradient with
  respect to an original coordinate is k times the gradient with respect to the scaled one.

Per-sphere colours: every shape returned carries the colour under the attribute
:data:`COLOR_ATTRIBUTE` as a *texture attribute* (Mitsuba's ``Shape`` keeps nested textures
as attributes): on the curve a texture that gathers by ``si.prim_index`` (segment j is
``plan(...).curve[j]``), on each built-in sphere a nested ``srgb`` texture.  Mitsuba's own
``{'type': 'mesh_attribute', 'name': 'face_color'}`` reads both (it reads black on
``ellipsoids``, whose attributes are not texture attributes), so no extra plugin is needed;
the default BSDF is ``diffuse`` with that reflectance.  Without colours the attribute reads
(1, 1, 1).  Gradients: Mitsuba 3.9.1 propagates gradients into curve control points but they are
wrong (measured against finite differences, docs/native-spheres.md); a caller that needs sphere-position gradients asks for built-in spheres (``builtin=True``).
"""
from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from typing import Dict, Optional

import numpy as np

#: Below this many spheres every one is a built-in ``sphere`` (10^3 of them render in about
#: a second; fewer cost nothing and keep every Mitsuba feature, gradients included).
FEW = 100
#: :func:`scene_scale` maps the smallest opaque radius to [this, twice this): curve spheres
#: were exact from radius 1 with 1e-5 r segments and from 8 with any segment >= 1e-7 r.
CURVE_RADIUS = 8.0
#: Radius range (world units, after rescaling) in which the curve spheres were measured exact.
CURVE_MIN_RADIUS = 1.0
CURVE_MAX_RADIUS = 1e5
#: Segment length of a curve sphere, in radii (shorter segments lose hits).
SEGMENT = 1e-5
#: A curve sphere's segment runs along the axis where its centre's coordinate is smallest;
#: beyond this many radii from the origin on that axis, 2 ulps exceed 5e-4 r.
MAX_OFFSET_RADII = 2000.0
#: Attribute name under which every returned shape carries its sphere's colour.
COLOR_ATTRIBUTE = "face_color"


@dataclass(frozen=True)
class SpherePlan:
    """Which input sphere goes where: ``curve[j]`` is the input index of segment j of the
    ``linearcurve`` shape, ``spheres`` the input indices drawn as built-in ``sphere`` shapes
    (shape key ``f'{prefix}_{i}'``)."""
    curve: np.ndarray
    spheres: np.ndarray


def _check(centers, radii, colors):
    c = np.asarray(centers, dtype=np.float64)
    r = np.asarray(radii, dtype=np.float64).reshape(-1)
    if c.ndim != 2 or c.shape[1] != 3:
        raise ValueError(f"sphere centres must have shape (N, 3), found {c.shape}")
    if r.shape[0] != c.shape[0]:
        raise ValueError(f"{c.shape[0]} sphere centres but {r.shape[0]} radii")
    if not (np.isfinite(c).all() and np.isfinite(r).all()):
        raise ValueError("sphere centres and radii must be finite")
    if (r <= 0).any():
        raise ValueError("sphere radii must be positive")
    if colors is not None:
        colors = np.asarray(colors, dtype=np.float32)
        if colors.shape != c.shape:
            raise ValueError(f"sphere colours must have shape {c.shape}, found {colors.shape}")
    return c, r, colors


def scene_scale(radii, opaque: bool = True) -> float:
    """The factor ``k`` for the whole scene that brings the smallest radius into
    ``[CURVE_RADIUS, 2*CURVE_RADIUS)``, so that rule 3 holds for every radius up to
    ``CURVE_MAX_RADIUS/k`` (at least 6000 times the smallest).  A power of two, so that scaling
    float32 coordinates is exact and adds no rounding.  1.0 when nothing would become a
    curve (transparent, or too few)."""
    r = np.asarray(radii, dtype=np.float64).reshape(-1)
    if not opaque or r.size < FEW:
        return 1.0
    if not (np.isfinite(r).all() and (r > 0).all()):
        raise ValueError("sphere radii must be finite and positive")
    return float(2.0 ** np.ceil(np.log2(CURVE_RADIUS / float(r.min()))))


def _segment_axis(c):
    return np.argmin(np.abs(c), axis=1)


def plan(centers, radii, *, opaque: bool, builtin: bool = False) -> SpherePlan:
    """Apply the selection rule (module docstring) to spheres in the caller's world units."""
    c, r, _ = _check(centers, radii, None)
    n = r.shape[0]
    if n < FEW or not opaque or builtin:
        curve = np.zeros(n, bool)
    else:
        curve = curve_mask(c, r)
    idx = np.arange(n)
    return SpherePlan(curve=idx[curve], spheres=idx[~curve])


def curve_mask(centers, radii) -> np.ndarray:
    """Rule 3 of the selection (module docstring) alone: which spheres, in the caller's
    (rescaled) world units, a curve draws exactly."""
    c = np.asarray(centers, np.float64)
    r = np.asarray(radii, np.float64).reshape(-1)
    off = np.abs(c).min(axis=1) if len(r) else np.zeros(0)
    return (r >= CURVE_MIN_RADIUS) & (r <= CURVE_MAX_RADIUS) & (off <= MAX_OFFSET_RADII * r)


def control_points(centers, radii, segment: float = SEGMENT) -> np.ndarray:
    """(2N, 4) float32 control points (x, y, z, radius) of the curve spheres: the two ends of
    a segment ``max(segment*r, 2 ulp)`` long centred on each centre, along the axis of its
    smallest coordinate."""
    c = np.asarray(centers, np.float32)
    r = np.asarray(radii, np.float32).reshape(-1)
    n = c.shape[0]
    ax = _segment_axis(c)
    rows = np.arange(n)
    x = c[rows, ax]
    half = np.maximum(np.float32(segment / 2) * r, np.spacing(np.abs(x)))
    a, b = c.copy(), c.copy()
    a[rows, ax] = x - half
    b[rows, ax] = x + half
    # where rounding still gives one point (|x| huge against half), push b one more ulp
    same = a[rows, ax] == b[rows, ax]
    b[rows[same], ax[same]] = np.nextafter(b[rows[same], ax[same]], np.float32(np.inf))
    cp = np.empty((n, 2, 4), np.float32)
    cp[:, 0, :3], cp[:, 1, :3] = a, b
    cp[:, :, 3] = r[:, None]
    return cp.reshape(2 * n, 4)


def write_curve_file(path, centers, radii) -> None:
    """The curve spheres as Mitsuba's ``linearcurve`` text file (for XML export: ``{'type':
    'linearcurve', 'filename': path}`` loads the same shape, without the colours)."""
    write_segments(path, control_points(centers, radii))


def write_segments(path, points) -> None:
    """Two-point segments (``points``: their control points, x y z r per point) as Mitsuba's
    ``linearcurve`` text file, a blank line between curves (also :mod:`.bonds`); written to a
    temporary file beside ``path`` and renamed into place."""
    cp = np.asarray(points).reshape(-1, 2, 4)
    fd, tmp = tempfile.mkstemp(suffix=".txt", dir=os.path.dirname(os.path.abspath(path)))
    try:
        with os.fdopen(fd, "w") as f:
            for seg in cp:
                f.write("%.9g %.9g %.9g %.9g\n%.9g %.9g %.9g %.9g\n\n" % tuple(seg.ravel().tolist()))
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _classes():
    import drjit as dr
    import mitsuba as mi

    class PrimitiveColorTexture(mi.Texture):
        """Per-primitive colours of one shape, gathered by ``si.prim_index``; attached to the
        curve as its :data:`COLOR_ATTRIBUTE` texture attribute.  ``colors`` traverses as a
        differentiable ``Float`` (3 per primitive)."""

        def __init__(self, colors):
            mi.Texture.__init__(self, mi.Properties())
            self.colors = mi.Float(np.ascontiguousarray(colors, np.float32).ravel())

        def _value(self, si, active):
            return dr.gather(mi.Color3f, self.colors, si.prim_index, active)

        def eval(self, si, active=True):
            return self._value(si, active)

        def eval_3(self, si, active=True):
            return self._value(si, active)

        def eval_1(self, si, active=True):
            return mi.luminance(self._value(si, active))

        def eval_1_grad(self, si, active=True):
            return mi.Vector2f(0.0)

        def mean(self):
            return float(np.mean(np.array(self.colors))) if dr.width(self.colors) else 0.0

        def sample_spectrum(self, si, sample, active=True):
            return mi.Vector3f(0.0), self._value(si, active)

        def pdf_spectrum(self, si, active=True):
            return dr.zeros(mi.Color3f)

        def is_spatially_varying(self):
            return True

        def traverse(self, cb):
            cb.put("colors", self.colors, mi.ParamFlags.Differentiable)

        def parameters_changed(self, keys):
            pass

        def to_string(self):
            return f"PrimitiveColorTexture[{dr.width(self.colors) // 3} colours]"

    return PrimitiveColorTexture


_CLASSES: Dict[str, type] = {}


def fill_curve(shape, points, n: int):
    """Put ``n`` two-point segments into a loaded ``linearcurve`` (``points``: their control
    points, x y z r per point) and return it. Mitsuba reads curves only from a file, so a
    two-point seed file is loaded and its buffers replaced (also :mod:`.bonds`)."""
    import mitsuba as mi
    p = mi.traverse(shape)
    p["control_points"] = mi.Float(np.asarray(points).ravel())
    p["segment_indices"] = mi.UInt32(np.arange(n, dtype=np.uint32) * 2)
    p["control_point_count"] = 2 * n
    p.update()
    return shape


def _variant_classes():
    import mitsuba as mi
    v = mi.variant()
    if v not in _CLASSES:
        _CLASSES[v] = _classes()
    return _CLASSES[v]


def _use_variant(variant: str):
    try:
        import mitsuba as mi
    except ImportError as e:  # optional extra: fail only when used
        raise ImportError("the native Mitsuba target needs mitsuba: pip install mitsuba") from e
    if mi.variant() != variant:
        if variant not in mi.variants():
            raise ValueError(f"Mitsuba variant {variant!r} is not available "
                             f"(have: {', '.join(mi.variants())})")
        mi.set_variant(variant)
    return mi, _variant_classes()


def segment_colors(colors):
    """A texture of per-primitive colours (float (N, 3)), gathered by ``si.prim_index``; a
    BSDF given it as reflectance colours each segment of the curve it is attached to."""
    return _variant_classes()(colors)


_SEED: Dict[str, str] = {}


def seed_file() -> str:
    """A two-point curve file, written once per process (Mitsuba reads curves only from a
    file; the buffers are replaced after loading: :func:`fill_curve`; also :mod:`.bonds`)."""
    path = _SEED.get("path")
    if path is None or not os.path.exists(path):
        d = tempfile.mkdtemp(prefix="tachyon2mi-curve-")
        path = os.path.join(d, "seed.txt")
        with open(path, "w") as f:
            f.write("0 0 0 1\n1 0 0 1\n")
        import atexit
        import shutil
        atexit.register(shutil.rmtree, d, True)
        _SEED["path"] = path
    return path


def curve_shape(centers, radii, bsdf, colors=None, *, name: Optional[str] = None,
                segment: float = SEGMENT):
    """A loaded ``linearcurve`` ``mi.Shape`` whose segment j is sphere j (every sphere
    must pass :func:`curve_mask`); ``bsdf`` a loaded BSDF (or dict); ``colors`` (N, 3), when
    given, become its :data:`COLOR_ATTRIBUTE` texture attribute. Needs a variant set."""
    import mitsuba as mi
    d = {"type": "linearcurve", "filename": seed_file(), "bsdf": bsdf}
    if name is not None:
        d["id"] = name
    if colors is not None:
        d[COLOR_ATTRIBUTE] = _variant_classes()(colors)
    shape = mi.load_dict(d)
    return fill_curve(shape, control_points(centers, radii, segment), int(np.asarray(radii).reshape(-1).shape[0]))


def _curve_shape(mi, prim_color, centers, radii, colors, bsdf, segment=SEGMENT):
    """A loaded ``linearcurve`` shape holding the spheres (Mitsuba reads curves only from a
    file: load a two-point one, then replace its buffers)."""
    shape = mi.load_dict({"type": "linearcurve", "filename": seed_file(), "bsdf": bsdf,
                          COLOR_ATTRIBUTE: prim_color(colors)})
    return fill_curve(shape, control_points(centers, radii, segment), centers.shape[0])


def sphere_shapes(centers: np.ndarray, radii: np.ndarray, colors: Optional[np.ndarray] = None, *,
                  bsdf: Optional[dict] = None, opaque: bool = True, variant: str = "llvm_ad_rgb",
                  builtin: bool = False, prefix: str = "sphere") -> Dict[str, object]:
    """Mitsuba scene-dict entries for the spheres, chosen by the rule in the module docstring.

    ``centers`` (N, 3) and ``radii`` (N,) are in the units the scene will be rendered in:
    after the caller's rescaling by :func:`scene_scale`.  ``bsdf``: one BSDF dict for all of
    them (instantiated once and shared); when omitted, a ``diffuse`` BSDF reading the
    per-sphere colours through ``mesh_attribute`` (or Mitsuba's default grey when there are
    none).  ``builtin=True``
    forces built-in spheres (e.g. for gradients of positions).  Returns ``{key: entry}`` to
    merge into a ``mi.load_dict`` scene dict:

    * ``f'{prefix}_curve'``: a loaded ``mi.Shape`` (``linearcurve``), segment j = input sphere
      ``plan(...).curve[j]``, colours as its :data:`COLOR_ATTRIBUTE` texture attribute;
    * ``f'{prefix}_{i}'``: a built-in ``sphere`` dict for input sphere ``i``, its colour a
      nested ``srgb`` texture under :data:`COLOR_ATTRIBUTE`.
    """
    c, r, col = _check(centers, radii, colors)
    mi, prim_color = _use_variant(variant)
    p = plan(c, r, opaque=opaque, builtin=builtin)
    if bsdf is None:
        bsdf = ({"type": "diffuse", "reflectance": {"type": "mesh_attribute",
                                                    "name": COLOR_ATTRIBUTE}}
                if col is not None else {"type": "diffuse"})
    if col is None:
        col = np.ones(c.shape, np.float32)
    out: Dict[str, object] = {}
    if c.shape[0] == 0:
        return out
    shared = mi.load_dict(bsdf) if isinstance(bsdf, dict) else bsdf
    if p.curve.size:
        out[f"{prefix}_curve"] = _curve_shape(mi, prim_color, c[p.curve], r[p.curve],
                                              col[p.curve], shared)
    for i in p.spheres.tolist():
        out[f"{prefix}_{i}"] = {
            "type": "sphere", "center": c[i].tolist(), "radius": float(r[i]),
            # an 'srgb' texture object (a plain 'rgb' value would be a property, not a
            # texture attribute); in RGB variants it holds the colour as given
            COLOR_ATTRIBUTE: {"type": "srgb", "color": col[i].tolist(), "unbounded": True},
            "bsdf": shared,
        }
    return out
