"""Many spheres as genuine Mitsuba shapes: which representation, and the scene scale it needs.

This module owns one decision of the native Mitsuba target: how SPHERE statements become
shapes that Mitsuba's own integrators (``path``, ``prb``, ``direct_projective``, ...) can
trace, exactly and fast.  Measured basis (``python -m tachyon2mi.bench.native_spheres``,
tables in ``docs/native-spheres.md``; Mitsuba 3.9.1, Dr.Jit 1.5, ``llvm_ad_rgb``):

* A built-in ``sphere`` per sphere is exact everywhere -- its Embree callback solves the
  quadratic in float64 -- and handles rays that start inside (transparent spheres), but each
  one is a separate shape: an N-way dispatch per ray, so 10^4 of them already take seconds
  per render.
* One ``ellipsoids`` shape holds 10^6 spheres, loads in about a second and renders in a
  fraction of one, but (read in ``src/shapes/ellipsoids.cpp`` at v3.9.1) it culls back faces
  with no option to turn that off (a ray starting inside misses the sphere), and its
  closest-approach step divides by ``|d|`` where ``|d|^2`` is meant; ``d`` has length ``1/s``
  in unit-sphere space (``s`` = radius x extent), so the shifted origin lands about
  ``P = (D/r)*|1/s - 1|`` radii off the closest point and float32 loses the hit.  No choice of
  ``extent``, scale or quaternion changes ``|d| = 1/s``: only a world where the radius is 1
  removes the error.  Even at ``s = 1`` its float32 arithmetic leaves ~1.2-1.7e-3 r at
  10^4 radii near the rim (within 1e-3 r up to 3000 radii).

Selection rule (per sphere; constants below come from the measured sweep):

1. fewer than :data:`FEW` spheres in the call -> every sphere a built-in ``sphere``
   (exact, and that few cost nothing);
2. ``opaque=False`` -> built-in ``sphere`` (ellipsoids cull rays starting inside);
3. ``reach/r <= MAX_REACH_RADII`` and ``(reach/r)*|1/r - 1| <= MAX_OFFSET_RADII`` (``r`` in
   the caller's -- possibly rescaled -- world units) -> the one ``ellipsoids`` shape;
4. otherwise a built-in ``sphere``.

To put as many spheres as possible into rule 3, rescale the WHOLE scene by
:func:`scene_scale` first (it maps the best-populated radius band to 1) and call
:func:`sphere_shapes` with the rescaled centres, radii and reach.  How the caller applies a
scale ``k`` to the rest of the scene, so that the image stays the same:

* every position and length x k: shape centres/vertices/radii, cylinder ends, rectangle and
  disk sizes, light positions, camera origin (``to_world`` translation), orthographic
  extents, ``thinlens`` ``focus_distance`` and ``aperture_radius``, world-space texture
  scales; directions, ``fov`` and up vectors unchanged;
* ``point``/``spot`` intensity x k^2 (Mitsuba's 1/d^2 fall-off); ``directional`` irradiance,
  area-emitter radiance and ``constant``/``envmap`` radiance unchanged;
* media: ``sigma_t`` x 1/k (grid ``to_world`` scaled like any position);
* ray lengths reported by Mitsuba (``si.t``) are k times the original; a gradient with
  respect to an original coordinate is k times the gradient with respect to the scaled one.

Per-sphere colours: every shape this module returns carries the colour under the attribute
:data:`COLOR_ATTRIBUTE` (a ``(N, 3)`` tensor on the ellipsoids, a nested ``srgb`` texture on each
built-in sphere, where Mitsuba stores it as a texture attribute).  Mitsuba's ``mesh_attribute``
texture reads black on ellipsoids (they lack the spectral ``eval_attribute``), so read it with
the registered texture ``{'type': 'shape_attribute'}`` (:class:`ShapeAttributeTexture`), which
forwards to ``si.shape.eval_attribute_3``.  Without colours the attribute reads (1, 1, 1).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Optional

import numpy as np

#: Below this many spheres every one is a built-in ``sphere`` (10^3 render in ~0.5-1 s warm).
FEW = 100
#: ``ellipsoids`` stay within 1e-3 r up to this many radii from the ray origin (at s = 1).
MAX_REACH_RADII = 3000.0
#: ...and while the closest-approach offset ``(D/r)*|1/r - 1|`` stays below this many radii.
MAX_OFFSET_RADII = 30.0
#: Attribute name under which every returned shape carries its sphere's colour.
COLOR_ATTRIBUTE = "face_color"
#: Plugin name of :class:`ShapeAttributeTexture`.
TEXTURE_PLUGIN = "shape_attribute"


@dataclass(frozen=True)
class SpherePlan:
    """Which input sphere goes where: ``ellipsoids[j]`` is the input index of the j-th row of
    the ellipsoids shape, ``spheres`` the input indices drawn as built-in ``sphere`` shapes
    (shape key ``f'{prefix}_{i}'``)."""
    ellipsoids: np.ndarray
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


def default_reach(centers, radii) -> float:
    """The diagonal of the spheres' bounding box: the reach assumed when the caller gives none
    (a camera within about one scene extent of the spheres).  Pass the real one --
    :func:`reach_from` -- when the camera is farther."""
    c, r, _ = _check(centers, radii, None)
    if c.shape[0] == 0:
        return 0.0
    lo, hi = (c - r[:, None]).min(0), (c + r[:, None]).max(0)
    return float(np.linalg.norm(hi - lo))


def reach_from(origin, centers, radii) -> float:
    """Longest distance a ray travels to a sphere: from ``origin`` (the camera) to the farthest
    sphere surface, or across the spheres' bounding box (secondary rays), whichever is larger."""
    c, r, _ = _check(centers, radii, None)
    if c.shape[0] == 0:
        return 0.0
    far = float((np.linalg.norm(c - np.asarray(origin, dtype=np.float64), axis=1) + r).max())
    return max(far, default_reach(c, r))


def _eligible(radii, reach, opaque):
    """Mask of spheres that could be ellipsoids at some scale (rules 2 and the reach of 3)."""
    if not opaque:
        return np.zeros(radii.shape, bool)
    return reach / radii <= MAX_REACH_RADII


def scene_scale(radii, reach: float, opaque: bool = True) -> float:
    """The factor ``k`` for the whole scene that puts the most spheres into rule 3.

    Sphere ``i`` (radius ``r_i``, ``D_i = reach/r_i`` radii) qualifies at scale ``k = 1/rc``
    when ``D_i*|rc/r_i - 1| <= MAX_OFFSET_RADII``, i.e. ``rc`` within ``MAX_OFFSET_RADII*r_i/D_i``
    of ``r_i``; the best ``rc`` is the point covered by most of these intervals (a sweep over
    their ends).  Returns 1.0 when no sphere can be an ellipsoid, so that nothing moves for
    nothing.  ``reach`` is in the same (unscaled) units as ``radii``; scale it by ``k`` too."""
    r = np.asarray(radii, dtype=np.float64).reshape(-1)
    if r.size == 0 or not reach > 0:
        return 1.0
    ok = _eligible(r, float(reach), opaque)
    if not ok.any():
        return 1.0
    rs = r[ok]
    half = MAX_OFFSET_RADII * rs * rs / float(reach)
    lo, hi = rs - half, rs + half
    # Sweep: +1 at each interval start, -1 just after each end; starts before ends at a tie.
    pos = np.concatenate([lo, hi])
    step = np.concatenate([np.ones(lo.size), -np.ones(hi.size)])
    order = np.lexsort((-step, pos))
    cover = np.cumsum(step[order])
    best = int(np.argmax(cover))
    rc = float(pos[order][best])
    # Centre rc inside the winning overlap [rc, next end] so rounding keeps every member in.
    ends = hi[(lo <= rc) & (hi >= rc)]
    rc = 0.5 * (rc + float(ends.min()))
    return 1.0 / rc


def plan(centers, radii, *, opaque: bool, reach: Optional[float] = None) -> SpherePlan:
    """Apply the selection rule (module docstring) to spheres in the caller's world units."""
    c, r, _ = _check(centers, radii, None)
    n = r.shape[0]
    reach = default_reach(c, r) if reach is None else float(reach)
    if n < FEW:
        ell = np.zeros(n, bool)
    else:
        d = reach / r
        ell = _eligible(r, reach, opaque) & (d * np.abs(1.0 / r - 1.0) <= MAX_OFFSET_RADII)
    idx = np.arange(n)
    return SpherePlan(ellipsoids=idx[ell], spheres=idx[~ell])


def _texture_class():
    import drjit as dr
    import mitsuba as mi

    class ShapeAttributeTexture(mi.Texture):
        """Texture that reads a 3-channel attribute of the shape that was hit
        (``si.shape.eval_attribute_3``): per-sphere colours of ``ellipsoids`` and of built-in
        spheres built by :func:`sphere_shapes`.  Parameter ``name`` (default
        :data:`COLOR_ATTRIBUTE`)."""

        def __init__(self, props):
            mi.Texture.__init__(self, props)
            self.name = props.get("name", COLOR_ATTRIBUTE)

        def _value(self, si, active):
            return si.shape.eval_attribute_3(self.name, si, active)

        def eval(self, si, active=True):
            return self._value(si, active)

        def eval_3(self, si, active=True):
            return self._value(si, active)

        def eval_1(self, si, active=True):
            return mi.luminance(self._value(si, active))

        def eval_1_grad(self, si, active=True):
            return mi.Vector2f(0.0)

        def mean(self):
            return 0.5

        def sample_spectrum(self, si, sample, active=True):
            return mi.Vector3f(0.0), self._value(si, active)

        def pdf_spectrum(self, si, active=True):
            return dr.zeros(mi.Color3f)

        def is_spatially_varying(self):
            return True

        def traverse(self, cb):
            pass

        def parameters_changed(self, keys):
            pass

        def to_string(self):
            return f"ShapeAttributeTexture[name={self.name!r}]"

    return ShapeAttributeTexture


_REGISTERED = set()


def register_texture() -> None:
    """Register ``shape_attribute`` for the current Mitsuba variant (idempotent)."""
    import mitsuba as mi
    v = mi.variant()
    if v is None:
        raise RuntimeError("set a Mitsuba variant before registering 'shape_attribute'")
    if v not in _REGISTERED:
        cls = _texture_class()
        mi.register_texture(TEXTURE_PLUGIN, lambda props: cls(props))
        _REGISTERED.add(v)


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
    register_texture()
    return mi


def sphere_shapes(centers: np.ndarray, radii: np.ndarray, colors: Optional[np.ndarray] = None, *,
                  bsdf: Optional[dict] = None, opaque: bool = True, variant: str = "llvm_ad_rgb",
                  reach: Optional[float] = None, prefix: str = "sphere") -> Dict[str, dict]:
    """Mitsuba scene-dict entries for the spheres, chosen by the rule in the module docstring.

    ``centers`` (N, 3), ``radii`` (N,) and ``reach`` are in the units the scene will be
    rendered in: after the caller's rescaling by :func:`scene_scale`, if any.  ``reach``
    defaults to :func:`default_reach`.  ``bsdf``: one BSDF dict shared by all of them; when
    omitted, a ``diffuse`` BSDF reading the per-sphere colours (or Mitsuba's default when
    there are none).  Returns ``{key: dict}`` to merge into a ``mi.load_dict`` scene dict:

    * ``f'{prefix}_ellipsoids'``: one ``ellipsoids`` shape (``extent`` 1, identity quaternions,
      the colours as the ``(N, 3)`` attribute :data:`COLOR_ATTRIBUTE`), rows in the order of
      :func:`plan`'s ``ellipsoids``;
    * ``f'{prefix}_{i}'``: a built-in ``sphere`` for input sphere ``i``, its colour as a nested
      ``srgb`` texture under :data:`COLOR_ATTRIBUTE`;
    * ``f'{prefix}_bsdf'``: the shared BSDF, which every shape above references (one BSDF
      instance, so per-sphere colours add no BSDF dispatch).
    """
    c, r, col = _check(centers, radii, colors)
    mi = _use_variant(variant)
    p = plan(c, r, opaque=opaque, reach=reach)
    if bsdf is None:
        bsdf = ({"type": "diffuse", "reflectance": {"type": TEXTURE_PLUGIN}}
                if col is not None else {"type": "diffuse"})
    if col is None:
        col = np.ones(c.shape, np.float32)
    out: Dict[str, dict] = {f"{prefix}_bsdf": bsdf} if c.shape[0] else {}
    ref = {"type": "ref", "id": f"{prefix}_bsdf"}
    e = p.ellipsoids
    if e.size:
        n = e.size
        out[f"{prefix}_ellipsoids"] = {
            "type": "ellipsoids",
            "centers": mi.TensorXf(np.ascontiguousarray(c[e], np.float32)),
            "scales": mi.TensorXf(np.ascontiguousarray(np.repeat(r[e, None], 3, 1), np.float32)),
            "quaternions": mi.TensorXf(np.tile(np.float32([0, 0, 0, 1]), (n, 1))),
            "extent": 1.0,  # the plugin's default is 3 (a Gaussian's support)
            COLOR_ATTRIBUTE: mi.TensorXf(np.ascontiguousarray(col[e], np.float32)),
            "bsdf": ref,
        }
    if p.spheres.size:
        for i in p.spheres.tolist():
            out[f"{prefix}_{i}"] = {
                "type": "sphere", "center": c[i].tolist(), "radius": float(r[i]),
                # an 'srgb' texture object (a plain 'rgb' value would be a property,
                # not a texture attribute); in RGB variants it holds the colour as given
                COLOR_ATTRIBUTE: {"type": "srgb", "color": col[i].tolist(), "unbounded": True},
                "bsdf": ref,
            }
    return out
