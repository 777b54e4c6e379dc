"""Texture functions with no exact Mitsuba texture, baked into a grid (the physical look).

TEXFUNC 3 (marble), 4 (wood), 6 (cylindrical checker), 7 (cylindrical image) and 8
(spherical image) are not affine in the position, so :mod:`.materials` cannot give them as
one transformed grid. Where every primitive that uses such a texture is bounded, the
project's own Dr.Jit texture function (the one the faithful engine and the Tachyon look
evaluate) is sampled at the texel centres of a grid over the bounding box of those
primitives, ``BAKE_TEXELS`` texels along its longest side, and drawn as a ``volume``
texture (trilinear, clamped at the box). That is an approximation: detail finer than a
texel is blurred (a wood ring's edge spreads over one texel), and images 7/8 use their
finest MIP level. A texture that a PLANE, an infinite CYLINDER or a SCAPE uses has no such
box and keeps COLOR.
"""
from __future__ import annotations

from typing import Dict, Optional, Tuple

import numpy as np

from .. import model

BAKE_TEXELS = 96            # along the longest side of the box
BAKED = (3, 4, 6, 7, 8)


def _around(c: np.ndarray, r: np.ndarray):
    return c - r[:, None], c + r[:, None]


# geometry array -> the per-primitive (lo, hi) of its bounded primitives
BOUNDS = {
    "spheres": lambda a: _around(a.center, a.radius),
    "cylinders": lambda a: (np.minimum(a.base, a.apex) - a.radius[:, None],
                            np.maximum(a.base, a.apex) + a.radius[:, None]),
    "rings": lambda a: _around(a.center, a.outer),
    "boxes": lambda a: (np.minimum(a.min, a.max), np.maximum(a.min, a.max)),
    "triangles": lambda a: (a.vertices.min(1), a.vertices.max(1)),
}


def texture_boxes(scene: model.Scene) -> Dict[int, Optional[Tuple[np.ndarray, np.ndarray]]]:
    """Texture index -> the bounding box of the primitives using it, or None where an
    unbounded primitive (plane, infinite cylinder) or a SCAPE uses it."""
    g = scene.geometry
    parts: Dict[int, list] = {}
    for name, bounds in BOUNDS.items():
        arr = getattr(g, name)
        if not len(arr):
            continue
        lo, hi = bounds(arr)
        tex = np.asarray(arr.texture)
        for t in np.unique(tex):
            sel = tex == t
            parts.setdefault(int(t), []).append((lo[sel].min(0), hi[sel].max(0)))
    out: Dict[int, Optional[Tuple[np.ndarray, np.ndarray]]] = {
        k: (np.min([p[0] for p in v], 0), np.max([p[1] for p in v], 0)) for k, v in parts.items()}
    unbounded = [g.planes.texture, g.infinite_cylinders.texture,
                 np.array([sc.texture for sc in g.scapes], np.int64)]
    for arr in unbounded:
        for k in np.unique(np.asarray(arr, np.int64)):
            out[int(k)] = None
    return out


def bake(tex: model.Texture, image, box, factor: float) -> Optional[Tuple[np.ndarray, list]]:
    """(grid data (z, y, x, 3), the grid's 4×4 to_world) of C × ``factor`` over ``box``, or
    None without a box."""
    if box is None or tex.texfunc not in BAKED:
        return None
    import mitsuba as mi
    from .. import texfuncs
    lo, hi = np.asarray(box[0], np.float64), np.asarray(box[1], np.float64)
    size = np.maximum(hi - lo, 1e-9 * max(float(np.max(hi - lo)), 1e-300))
    n = np.clip(np.ceil(BAKE_TEXELS * size / size.max()), 2, BAKE_TEXELS).astype(int)   # x, y, z
    axes = [lo[k] + (np.arange(n[k]) + 0.5) / n[k] * size[k] for k in range(3)]
    Z, Y, X = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    fn = texfuncs.build(tex, image)
    p = mi.Point3f(mi.Float(X.ravel()), mi.Float(Y.ravel()), mi.Float(Z.ravel()))
    col = fn.eval(p, mi.Float(0.0), mi.Color3f(*[float(c) for c in tex.color]))
    # a channel that is a constant comes back as one value: broadcast it
    data = np.stack([np.broadcast_to(np.asarray(col[k], np.float64).ravel(), X.size) for k in range(3)],
                    -1).reshape(n[2], n[1], n[0], 3)
    data = np.nan_to_num(data, nan=0.0) * factor
    m = np.eye(4)
    m[:3, :3] = np.diag(size)
    m[:3, 3] = lo
    return data, m.tolist()
