"""Camera-centre gradients by moving the world instead of the sensor.

Mitsuba 3.9.1 gives the sensor's ``to_world`` no gradient, so ``camera.center`` has none.
Moving the camera by +t renders the same image as moving every shape and every emitter
by −t (a constant environment and the film background do not move), and the shapes'
transforms and vertex positions are differentiable: :class:`WorldShift` writes that
motion into the scene's own Mitsuba parameters, so ``dr.grad(t)`` after a backward pass
is the gradient of the loss with respect to the camera centre. Used by
``python -m tachyon2mi.bench.native_gradients --kinds camera_centre`` and
``scenes/fit_native_camera.py --method shift`` (docs/native_gradients.md).
"""
from __future__ import annotations

from typing import Dict


class WorldShift:
    """``WorldShift(ts).apply(t)`` moves every shape and emitter of the native scene ``ts``
    by −t (a ``mi.Vector3f``, gradients kept); ``apply(None)`` puts them back."""

    def __init__(self, ts):
        import drjit as dr
        import mitsuba as mi
        self._ts = ts
        p = ts.params
        self._base: Dict[str, object] = {}
        self._normal: Dict[str, tuple] = {}       # planes: only motion along the normal shows
        for k in list(p.properties.keys()):
            if k.startswith("sensor."):
                continue
            if k.endswith(".to_world") or k.endswith(".vertex_positions") or k.endswith(".position"):
                v = mi.SceneParameters.__getitem__(p, k)
                self._base[k] = type(v)(dr.detach(v)) if not isinstance(v, mi.Transform4f) else \
                    mi.Transform4f(dr.detach(v.matrix))
                if k.startswith("plane_") and k.endswith(".to_world"):
                    import numpy as np
                    n = np.array(v.matrix, np.float64).reshape(4, 4)[:3, 2]
                    self._normal[k] = tuple(float(x) for x in n / max(np.linalg.norm(n), 1e-300))

    def keys(self):
        return list(self._base)

    def apply(self, t) -> None:
        import drjit as dr
        import mitsuba as mi
        p = self._ts.params
        for k, base in self._base.items():
            if t is None:
                v = base
            elif k in self._normal:
                # a PLANE is a huge rectangle: sliding it in its own plane changes nothing
                # but far edges, and would make it a silhouette shape for nothing
                n = self._normal[k]
                along = [t[j] * n[j] for j in range(3) if abs(n[j]) > 1e-12]
                if not along:
                    continue
                s = along[0]
                for a in along[1:]:
                    s = s + a
                v = mi.Transform4f().translate(-mi.Vector3f(*n) * s) @ base
            elif k.endswith(".to_world"):
                v = mi.Transform4f().translate(-t) @ base
            elif k.endswith(".vertex_positions"):
                v = dr.ravel(dr.unravel(mi.Point3f, base) - t)
            else:
                v = mi.Point3f(base) - t
            mi.SceneParameters.__setitem__(p, k, v)
        p.update()
