"""``ts.params`` of the native engine: Tachyon-named keys over Mitsuba's own.

A Tachyon key holds a Dr.Jit variable (created on first read from the scene model);
:meth:`NativeParams.update` rebuilds from it the Mitsuba parameters it drives, inside
the AD graph, so that ``dr.enable_grad(p[key])`` + ``dr.backward(loss)`` give
``dr.grad(p[key])``:

==============================  ===============================================================
``sphere.<i>.center|radius``    ``sphere_<i>.to_world`` = translate(center) · scale(radius)
``cylinder.<i>.base|apex|radius`` ``cylinder_<i>.to_world`` (look-at base→apex · scale(r, r, |apex−base|)),
                                or its segment of ``bonds_t<k>.control_points`` (a bond curve, values only)
``mesh.<k>.vertex_positions``   ``mesh_<k>.vertex_positions`` itself (flat (3V,) Float)
``light.<i>.position``          ``light_<i>.position`` (point), ``.to_world`` (area sphere, spot, disk)
``light.<i>.direction``         ``light_<i>.to_world`` (directional; far sphere with gradients)
``light.<i>.color``             intensity / irradiance / radiance = COLOR × the build's scale
``camera.center|viewdir|updir|zoom`` the sensor the compiler builds from the changed camera: ``to_world``
                                and ``x_fov``, ``aperture_radius`` or ``window``/``lens`` (values only)
``texture.<name>.color``        the texture's BSDF reflectance = COLOR × DIFFUSE
``texture.<name>.opacity``      its ``mask`` opacity (textures made with OPACITY < 1)
==============================  ===============================================================
"""
from __future__ import annotations

from typing import Callable, Dict, List, Tuple

import numpy as np


def _ids(v):
    import drjit as dr
    if dr.depth_v(v) > 1:
        return tuple((v[k].index, v[k].index_ad) for k in range(len(v)))
    return (v.index, v.index_ad)


def _params_class():
    import drjit as dr
    import mitsuba as mi
    from . import camera as cammod, shapes as shapemod

    T = mi.Transform4f

    class NativeParams(mi.SceneParameters):
        def __init__(self, ts):
            raw = mi.traverse(ts.scene)
            super().__init__(raw.properties, raw.hierarchy)
            self._ts = ts
            self._make: Dict[str, Callable] = {}        # key -> () -> initial variable
            self._drives: Dict[str, Tuple[str, ...]] = {}   # key -> the group it belongs to
            self._groups: Dict[str, Callable] = {}      # group -> apply() -> [(node, key, value)]
            self._vars: Dict[str, object] = {}
            self._seen: Dict[str, tuple] = {}
            self._alias: Dict[str, str] = {}
            # keys are in the model's units; the Mitsuba scene is k times larger (.world_scale)
            self._k = float(getattr(ts.built, "world_scale", 1.0))
            self._curves = _CurveKeys(self, ts.built, ts.model)
            self._make = _LazyKeys(self._make, self._curves.maker)
            self._drives = _LazyKeys(self._drives, self._curves.group)
            # Tachyon's vertex normals (STRI, VCSTRI, SCAPE) as built: Mitsuba recomputes a
            # mesh's normals from its positions whenever they change, which would turn
            # smooth triangles faceted; update() puts these back
            self._normals: Dict[str, object] = {}
            self._moved: set = set()
            for m in ts.built.mesh_info:
                nk = f"{m.key}.vertex_normals"
                if nk in raw.properties and dr.width(raw[nk]) > 0:
                    self._normals[m.key] = type(raw[nk])(dr.detach(raw[nk]))
            self._build()

        # ---------------------------------------------------------------- keys
        def _var(self, key):
            if key not in self._vars:
                self._vars[key] = self._make[key]()
                self._seen[key] = _ids(self._vars[key])
            return self._vars[key]

        def _add(self, group, keys_makers, apply):
            for k, mk in keys_makers.items():
                self._make[k] = mk
                self._drives[k] = group
            self._groups[group] = apply

        def _build(self):
            ts = self._ts
            b = ts.built
            g = ts.model.geometry
            P3 = lambda a: (lambda a=np.asarray(a, np.float64): mi.Point3f(*[float(x) for x in a]))
            V3 = lambda a: (lambda a=np.asarray(a, np.float64): mi.Vector3f(*[float(x) for x in a]))
            F1 = lambda x: (lambda x=float(x): mi.Float(x))
            C3 = lambda a: (lambda a=np.asarray(a, np.float64): mi.Color3f(*[float(x) for x in a]))
            k = self._k
            for i, key in b.sphere_keys.items():
                grp = f"sphere.{i}"

                def apply(i=i, key=key):
                    c = self._var(f"sphere.{i}.center") * k
                    r = self._var(f"sphere.{i}.radius") * k
                    return [(None, f"{key}.to_world", T().translate(c) @ T().scale(mi.Vector3f(r, r, r)))]
                self._add(grp, {f"sphere.{i}.center": P3(g.spheres.center[i]),
                                f"sphere.{i}.radius": F1(g.spheres.radius[i])}, apply)
            self._groups.update(self._curves.groups())
            for i, key in b.cylinder_keys.items():
                def apply(i=i, key=key):
                    v = [self._var(f"cylinder.{i}.{n}") * k for n in ("base", "apex", "radius")]
                    return [(None, f"{key}.to_world", shapemod.cylinder_transform(v[0], v[1], v[2], T))]
                c = g.cylinders
                self._add(f"cylinder.{i}", {f"cylinder.{i}.base": P3(c.base[i]), f"cylinder.{i}.apex": P3(c.apex[i]),
                                            f"cylinder.{i}.radius": F1(c.radius[i])}, apply)
            for i, (key, j) in b.bond_segments.items():
                def apply(i=i, key=key, j=j):
                    # segment j of the curve: 8 floats (base, r, apex, r) of its control points
                    v = [self._var(f"cylinder.{i}.{n}") * k for n in ("base", "apex", "radius")]   # world units
                    cp = f"{key}.control_points"
                    buf = mi.Float(mi.SceneParameters.__getitem__(self, cp))
                    vals = [v[0].x, v[0].y, v[0].z, v[2], v[1].x, v[1].y, v[1].z, v[2]]
                    for q, x in enumerate(vals):
                        dr.scatter(buf, mi.Float(x), mi.UInt32(8 * j + q))
                    return [(None, cp, buf)]
                c = g.cylinders
                self._add(f"cylinder.{i}", {f"cylinder.{i}.base": P3(c.base[i]), f"cylinder.{i}.apex": P3(c.apex[i]),
                                            f"cylinder.{i}.radius": F1(c.radius[i])}, apply)
            for j, m in enumerate(b.mesh_info):
                if k == 1.0:
                    self._alias[f"mesh.{j}.vertex_positions"] = f"{m.key}.vertex_positions"
                    continue

                def apply(j=j, key=m.key):
                    return [(None, f"{key}.vertex_positions", self._var(f"mesh.{j}.vertex_positions") * k)]
                mk = (lambda key=m.key: mi.Float(dr.detach(mi.SceneParameters.__getitem__(
                    self, f"{key}.vertex_positions"))) / k)
                self._add(f"mesh.{j}", {f"mesh.{j}.vertex_positions": mk}, apply)
            for li in b.light_info:
                self._light(li, P3, V3, C3)
            self._camera(P3, V3, F1)
            self._textures(C3, F1)

        def _light(self, li, P3, V3, C3):
            i, key = li.index, li.key
            l = self._ts.model.lights[i]
            keys = {f"light.{i}.color": C3(l.color)}
            k = self._k
            if li.position is not None:
                keys[f"light.{i}.position"] = P3(np.asarray(li.position, np.float64) / k)
            if li.direction is not None:
                keys[f"light.{i}.direction"] = V3(li.direction)
            col_key = {"point": "intensity.value", "spot": "intensity.value", "directional": "irradiance.value",
                       "sphere": "emitter.radiance.value", "disk": "emitter.radiance.value",
                       "far_sphere": "emitter.radiance.value", "tachyon_point": "color",
                       "tachyon_directional": "irradiance.value"}[li.kind]
            scale = li.color_scale * float(self._ts.model.settings.light_scale)

            def look(p, d):
                d = dr.normalize(d)
                up = dr.select(dr.abs(d.y) < 0.9, mi.Vector3f(0, 1, 0), mi.Vector3f(1, 0, 0))
                return T().look_at(origin=p, target=p + d, up=up)

            def apply(li=li, i=i, key=key):
                out = [(None, f"{key}.{col_key}", mi.Color3f(self._var(f"light.{i}.color")) * scale)]
                kind = li.kind
                if kind in ("point", "tachyon_point"):
                    out.append((None, f"{key}.position", mi.Point3f(self._var(f"light.{i}.position") * k)))
                    if kind == "tachyon_point" and li.direction is not None:
                        out.append((None, f"{key}.direction", mi.Vector3f(self._var(f"light.{i}.direction"))))
                elif kind == "sphere":
                    a = li.radius
                    out.append((None, f"{key}.to_world", T().translate(self._var(f"light.{i}.position") * k) @ T().scale(a)))
                elif kind in ("spot", "disk"):
                    tw = look(self._var(f"light.{i}.position") * k, mi.Vector3f(self._var(f"light.{i}.direction")))
                    if kind == "disk":
                        tw = tw @ T().scale(li.radius)
                    out.append((None, f"{key}.to_world", tw))
                elif kind in ("directional", "tachyon_directional"):
                    d = mi.Vector3f(self._var(f"light.{i}.direction"))
                    if kind == "directional":
                        out.append((None, f"{key}.to_world", look(mi.Point3f(0, 0, 0), d)))
                    else:
                        out.append((None, f"{key}.direction", d))
                elif kind == "far_sphere":
                    d = dr.normalize(mi.Vector3f(self._var(f"light.{i}.direction")))
                    c = mi.Point3f(*[float(x) for x in li.centre])
                    out.append((None, f"{key}.to_world", T().translate(c - d * li.distance) @ T().scale(li.radius)))
                return out
            self._add(f"light.{i}", keys, apply)

        def _camera(self, P3, V3, F1):
            ts = self._ts
            cam = ts.model.camera
            W, H = ts.built.width, ts.built.height
            kind = ts.built.sensor["type"]

            def apply():
                # the sensor the compiler builds from the changed camera (camera.py), so
                # every kind keeps its window, shift and lens; values only (Mitsuba 3.9.1
                # gives the sensor's parameters no gradient)
                val = lambda n: np.array(dr.detach(self._var(f"camera.{n}")), np.float64).ravel()
                pose = cammod.Pose(val("center"), val("viewdir"), val("updir"), float(val("zoom")[0]))
                d = cammod.rebuilt_dict(cammod.moved(cam, pose), W, H, kind, self._k)
                return [(None, f"sensor.{n}", v) for n, v in cammod.sensor_values(d, W, H).items()
                        if f"sensor.{n}" in self.properties]
            self._add("camera", {"camera.center": P3(cam.center), "camera.viewdir": V3(cam.viewdir),
                                 "camera.updir": V3(cam.updir), "camera.zoom": F1(cam.zoom)}, apply)

        def _textures(self, C3, F1):
            from ..compile.materials import stable_names
            ts = self._ts
            objs = ts.bsdf_objects
            ids = ts.texture_bsdf
            names = stable_names(ts.model.textures)
            self._curves.texture_names = {row: name for name, row in names.items()}
            for name, row in names.items():
                in_curves = self._curves.colour_curves(row)
                if row not in ids and not in_curves:
                    continue
                obj = objs[ids[row]] if row in ids else None
                own = mi.traverse(obj) if obj is not None else {}
                tex = ts.model.textures[row]
                refl = [k for k in own.keys() if k.endswith("reflectance.value") and "specular" not in k]
                keys = {}
                if refl or in_curves:
                    keys[f"texture.{name}.color"] = C3(tex.color)
                if "opacity.value" in own.keys():
                    keys[f"texture.{name}.opacity"] = F1(tex.opacity)
                if not keys:
                    continue

                def apply(name=name, obj=obj, refl=tuple(refl), kd=float(tex.diffuse), row=row):
                    out = []
                    if f"texture.{name}.color" in self._make:
                        c = mi.Color3f(self._var(f"texture.{name}.color")) * kd
                        out += [(obj, k, c) for k in refl]
                        out += self._curves.colour_writes(row)
                    if f"texture.{name}.opacity" in self._make:
                        out.append((obj, "opacity.value", mi.Float(self._var(f"texture.{name}.opacity"))))
                    return out
                self._add(f"texture.{name}", keys, apply)

        def tachyon_keys(self) -> List[str]:
            return list(self._make) + list(self._alias)

        # ------------------------------------------------------- mapping protocol
        def __contains__(self, key):
            return key in self._make or key in self._alias or key in self.properties

        def __getitem__(self, key):
            if key in self._make:
                return self._var(key)
            if key in self._alias:
                return super().__getitem__(self._alias[key])
            return super().__getitem__(key)

        def __setitem__(self, key, value):
            if key in self._make:
                cur = self._var(key)
                new = type(cur)(value)
                self._vars[key] = new
                return
            if key in self._alias:
                key = self._alias[key]
            if key.endswith(".vertex_positions") and key[:-len(".vertex_positions")] in self._normals:
                self._moved.add(key[:-len(".vertex_positions")])
            super().__setitem__(key, value)

        def keys(self):
            return self.tachyon_keys() + list(self.properties.keys())

        def __len__(self):
            return len(self.keys())

        def flags(self, key):
            if key in self._make:
                return mi.ParamFlags.Differentiable
            if key in self._alias:
                return super().flags(self._alias[key])
            return super().flags(key)

        def set_dirty(self, key):
            if key in self._make:
                return None
            if key in self._alias:
                key = self._alias[key]
            return super().set_dirty(key)

        # --------------------------------------------------------------- sync
        def _stale_groups(self):
            out = []
            for k, v in self._vars.items():
                if _ids(v) != self._seen.get(k) or dr.grad_enabled(v):
                    out.append(self._drives[k])
            return list(dict.fromkeys(out))

        def update(self, values=None):
            """Apply assigned Tachyon keys (and Mitsuba keys) to the scene."""
            if values is not None:
                for k, v in values.items():
                    if k in self:
                        self[k] = v
            self._sync()
            raw = mi.SceneParameters(self.properties, self.hierarchy)
            raw.update_candidates = self.update_candidates
            raw.nodes_to_update = self.nodes_to_update
            out = raw.update()
            if self._moved:
                for m in self._moved:
                    super().__setitem__(f"{m}.vertex_normals", type(self._normals[m])(self._normals[m]))
                self._moved = set()
                raw = mi.SceneParameters(self.properties, self.hierarchy)
                raw.update_candidates = self.update_candidates
                raw.nodes_to_update = self.nodes_to_update
                raw.update()
            return out

        def _sync(self):
            """Write every Mitsuba value a changed or gradient-enabled Tachyon key drives;
            returns ``{mitsuba key: (node, value)}`` of what it wrote."""
            written = {}
            by_obj = {}
            for grp in self._stale_groups():
                for node, k, v in self._groups[grp]():
                    if node is None:
                        super().__setitem__(k, v)
                        written[k] = (None, v)
                    else:
                        by_obj.setdefault(id(node), (node, mi.traverse(node)))[1][k] = v
                        written[f"<{type(node).__name__}>.{k}"] = (node, v)
            for node, p in by_obj.values():
                p.update()
            for k, v in self._vars.items():
                self._seen[k] = _ids(v)
            return written

        def grad_keys(self) -> List[str]:
            out = [k for k, v in self._vars.items() if dr.grad_enabled(v)]
            base = mi.SceneParameters.__getitem__
            out += [k for k in self._alias if dr.grad_enabled(base(self, self._alias[k]))]
            return out

        def render_params(self):
            """A plain ``mi.SceneParameters`` of the Mitsuba values that carry gradients
            (for ``mi.render``), or None."""
            written = self._sync()
            props = {}
            for k, (node, v) in written.items():
                if dr.grad_enabled(v):
                    if node is None:
                        props[k] = self.properties[k]
                    else:
                        props[k] = (v, None, node, mi.ParamFlags.Differentiable)
            for k, (v, idx, node, flags) in self.properties.items():
                if k in props:
                    continue
                val = v if idx is None else super().__getitem__(k)
                try:
                    on = dr.grad_enabled(val)
                except Exception:
                    on = False
                if on:
                    props[k] = self.properties[k]
            if not props:
                return None
            return mi.SceneParameters(props, dict(self.hierarchy))

    return NativeParams


_CLS = None


def params_for(ts):
    global _CLS
    if _CLS is None:
        _CLS = _params_class()
    return _CLS(ts)


class _LazyKeys(dict):
    """A dict with more keys answered on demand by ``lookup(key)`` (None: absent) and listed
    by ``lookup.keys()``: the curve spheres' two keys each, too many to build for 10⁶."""

    def __init__(self, base, lookup):
        super().__init__(base)
        self._lookup = lookup

    def __missing__(self, key):
        v = self._lookup(key)
        if v is None:
            raise KeyError(key)
        return v

    def __contains__(self, key):
        return dict.__contains__(self, key) or self._lookup(key) is not None

    def get(self, key, default=None):
        return self[key] if key in self else default

    def __iter__(self):
        yield from dict.__iter__(self)
        yield from self._lookup.__self__.keys()

    def __len__(self):
        return dict.__len__(self) + self._lookup.__self__.count()


class _CurveKeys:
    """``sphere.<i>.center|radius`` of the spheres drawn by a ``linearcurve``
    (:mod:`.sphere_groups`): variables in the model's units; a change rewrites the two control
    points of the sphere's segment (centre ± half a segment along its axis, radius) in the
    curve's ``control_points``, k times larger. One group per curve, so several spheres of one
    curve changed together all land in one write."""

    def __init__(self, params, built, model):
        self._p = params
        self._b = built
        self._model = model
        self._curve = getattr(built, "sphere_curve", None)
        if self._curve is not None and not len(getattr(built, "curves", ())):
            self._curve = None
        self._base = {}
        self._axis = {}

    def _parse(self, key):
        if self._curve is None or not isinstance(key, str) or not key.startswith("sphere."):
            return None
        parts = key.split(".")
        if len(parts) != 3 or parts[2] not in ("center", "radius") or not parts[1].isdigit():
            return None
        i = int(parts[1])
        if i >= len(self._curve) or self._curve[i] < 0:
            return None
        return i, parts[2]

    def maker(self, key):
        r = self._parse(key)
        if r is None:
            return None
        import mitsuba as mi
        i, f = r
        s = self._model.geometry.spheres
        if f == "center":
            return lambda: mi.Point3f(*[float(x) for x in s.center[i]])
        return lambda: mi.Float(float(s.radius[i]))

    def group(self, key):
        r = self._parse(key)
        return None if r is None else f"curve.{int(self._curve[r[0]])}"

    def keys(self):
        if self._curve is None:
            return
        for i in np.nonzero(self._curve >= 0)[0].tolist():
            yield f"sphere.{i}.center"
            yield f"sphere.{i}.radius"

    def count(self) -> int:
        return 0 if self._curve is None else 2 * int((self._curve >= 0).sum())

    def groups(self):
        if self._curve is None:
            return {}
        return {f"curve.{g}": (lambda g=g: self._apply(g)) for g in range(len(self._b.curves))}

    def colour_curves(self, row):
        """The curves whose per-segment colours include texture ``row``."""
        return [g for g in getattr(self._b, "curves", ()) if g.colors is not None and row in g.textures]

    def colour_writes(self, row):
        """``(colour texture, 'colors', value)`` for each curve holding texture ``row``: the
        build's colours with every texture key of that curve that was read applied (so that
        several textures changed together all land, whichever group is applied last)."""
        import drjit as dr
        import mitsuba as mi
        p = self._p
        out = []
        for g in self.colour_curves(row):
            obj = self._b.curve_colors[g.bsdf_id]
            col = mi.Float(np.ascontiguousarray(g.colors, np.float32).ravel())
            seg_tex = mi.UInt32(np.repeat(np.asarray(g.textures, np.uint32), 3))
            comp = mi.UInt32(np.tile(np.arange(3, dtype=np.uint32), len(g.textures)))
            for r in np.unique(g.textures).tolist():
                key = f"texture.{self.texture_names.get(r)}.color"
                if key not in p._vars:
                    continue
                c = mi.Color3f(p._var(key)) * float(self._model.textures[r].diffuse)
                c = dr.clip(c, 0.0, 1.0)
                val = dr.select(comp == 0, c.x, dr.select(comp == 1, c.y, c.z))
                col = dr.select(seg_tex == r, val, col)
            out.append((obj, "colors", col))
        return out

    def _warn_grad(self, i):
        if getattr(self, "_warned", False):
            return
        self._warned = True
        import warnings
        warnings.warn(f"sphere.{i}: this sphere is drawn by a linearcurve, which has no correct "
                      "gradients in Mitsuba 3.9.1; its gradient stays 0 (load with gradients=True "
                      "or sphere_shapes='builtin' for sphere gradients)", stacklevel=4)

    def _apply(self, g):
        import drjit as dr
        import mitsuba as mi
        from .spheres import SEGMENT
        grp = self._b.curves[g]
        key = f"{grp.key}.control_points"
        p = self._p
        if g not in self._base:
            self._base[g] = dr.detach(mi.SceneParameters.__getitem__(p, key))
            self._axis[g] = np.argmin(np.abs(np.asarray(grp.centers, np.float32)), axis=1)
        touched = sorted({r[0] for r in map(self._parse, list(p._vars)) if r is not None
                          and self._curve[r[0]] == g})
        k = p._k
        cp = mi.Float(self._base[g])
        for i in touched:
            j = int(self._b.sphere_segment[i])
            ax = int(self._axis[g][j])
            cv, rv = p._var(f"sphere.{i}.center"), p._var(f"sphere.{i}.radius")
            if dr.grad_enabled(cv) or dr.grad_enabled(rv):
                self._warn_grad(i)
            # detached: Mitsuba 3.9.1's control-point gradients are wrong (measured: the sign
            # of a sphere's x gradient flipped against finite differences, docs/native-spheres.md)
            c = mi.Point3f(dr.detach(cv)) * k
            r = mi.Float(dr.detach(rv)) * k
            # at least 2 float32 ulps of the coordinate, as spheres.control_points
            half = dr.maximum(r * (SEGMENT / 2), dr.abs(c[ax]) * 2.0 ** -22)
            for end, sign in ((0, -1.0), (1, 1.0)):
                row = (2 * j + end) * 4
                for comp in range(3):
                    v = c[comp] + sign * half if comp == ax else c[comp]
                    dr.scatter(cp, v, mi.UInt32(row + comp))
                dr.scatter(cp, r, mi.UInt32(row + 3))
        return [(None, key, cp)]
