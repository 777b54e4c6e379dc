"""``ts.params`` of the native engine: Tachyon-named keys over Mitsuba's own.

A Tachyon key holds a Dr.Jit variable (created on first read from the scene model);
:meth:`NativeParams.update` rebuilds from it the Mitsuba parameters it drives, inside
the AD graph, so that ``dr.enable_grad(p[key])`` + ``dr.backward(loss)`` give
``dr.grad(p[key])``:

==============================  ===============================================================
``sphere.<i>.center|radius``    ``sphere_<i>.to_world`` = translate(center) · scale(radius)
``cylinder.<i>.base|apex|radius`` ``cylinder_<i>.to_world`` (look-at base→apex · scale(r, r, |apex−base|))
``mesh.<k>.vertex_positions``   ``mesh_<k>.vertex_positions`` itself (flat (3V,) Float)
``light.<i>.position``          ``light_<i>.position`` (point), ``.to_world`` (area sphere, spot, disk)
``light.<i>.direction``         ``light_<i>.to_world`` (directional; far sphere with gradients)
``light.<i>.color``             intensity / irradiance / radiance = COLOR × the build's scale
``camera.center|viewdir|updir`` ``sensor.to_world`` (not differentiable in Mitsuba 3.9.1)
``camera.zoom``                 ``sensor.x_fov``
``texture.<name>.color``        the texture's BSDF reflectance = COLOR × DIFFUSE
``texture.<name>.opacity``      its ``mask`` opacity (textures made with OPACITY < 1)
==============================  ===============================================================
"""
from __future__ import annotations

import math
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
            # Tachyon's vertex normals (STRI, VCSTRI, SCAPE) as built: Mitsuba recomputes a
            # mesh's normals from its positions whenever they change, which would turn
            # smooth triangles faceted; update() puts these back
            self._normals: Dict[str, object] = {}
            self._moved: set = set()
            for m in ts.built.mesh_info:
                k = f"{m.key}.vertex_normals"
                if k in raw.properties and dr.width(raw[k]) > 0:
                    self._normals[m.key] = type(raw[k])(dr.detach(raw[k]))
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
            for i, key in b.sphere_keys.items():
                grp = f"sphere.{i}"

                def apply(i=i, key=key):
                    c = self._var(f"sphere.{i}.center")
                    r = self._var(f"sphere.{i}.radius")
                    return [(None, f"{key}.to_world", T().translate(c) @ T().scale(mi.Vector3f(r, r, r)))]
                self._add(grp, {f"sphere.{i}.center": P3(g.spheres.center[i]),
                                f"sphere.{i}.radius": F1(g.spheres.radius[i])}, apply)
            for i, key in b.cylinder_keys.items():
                def apply(i=i, key=key):
                    v = [self._var(f"cylinder.{i}.{n}") for n in ("base", "apex", "radius")]
                    return [(None, f"{key}.to_world", shapemod.cylinder_transform(v[0], v[1], v[2], T))]
                c = g.cylinders
                self._add(f"cylinder.{i}", {f"cylinder.{i}.base": P3(c.base[i]), f"cylinder.{i}.apex": P3(c.apex[i]),
                                            f"cylinder.{i}.radius": F1(c.radius[i])}, apply)
            for k, m in enumerate(b.mesh_info):
                self._alias[f"mesh.{k}.vertex_positions"] = f"{m.key}.vertex_positions"
            for li in b.light_info:
                self._light(li, P3, V3, C3)
            self._camera(P3, V3, F1)
            self._textures(C3, F1)

        def _light(self, li, P3, V3, C3):
            i, key = li.index, li.key
            l = self._ts.model.lights[i]
            keys = {f"light.{i}.color": C3(l.color)}
            if li.position is not None:
                keys[f"light.{i}.position"] = P3(li.position)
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
                    out.append((None, f"{key}.position", mi.Point3f(self._var(f"light.{i}.position"))))
                    if kind == "tachyon_point" and li.direction is not None:
                        out.append((None, f"{key}.direction", mi.Vector3f(self._var(f"light.{i}.direction"))))
                elif kind == "sphere":
                    a = li.radius
                    out.append((None, f"{key}.to_world", T().translate(self._var(f"light.{i}.position")) @ T().scale(a)))
                elif kind in ("spot", "disk"):
                    tw = look(self._var(f"light.{i}.position"), mi.Vector3f(self._var(f"light.{i}.direction")))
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

            def apply():
                c = self._var("camera.center")
                v = self._var("camera.viewdir")
                u = self._var("camera.updir")
                z = self._var("camera.zoom")
                view = dr.normalize(mi.Vector3f(v))
                right = dr.normalize(dr.cross(mi.Vector3f(u), view))
                up = dr.cross(view, right)
                tw = T().look_at(origin=mi.Point3f(c), target=mi.Point3f(c) + view, up=up) @ T().scale(mi.Vector3f(-1, 1, 1))
                out = [(None, "sensor.to_world", tw)]
                if "sensor.x_fov" in self.properties:
                    fy = 2 * dr.atan(0.5 / z)
                    out.append((None, "sensor.x_fov", dr.rad2deg(2 * dr.atan(dr.tan(fy / 2) * W / H))))
                return out
            self._add("camera", {"camera.center": P3(cam.center), "camera.viewdir": V3(cam.viewdir),
                                 "camera.updir": V3(cam.updir), "camera.zoom": F1(cam.zoom)}, apply)

        def _textures(self, C3, F1):
            from ..compile.materials import stable_names
            ts = self._ts
            table = ts.built
            objs = ts.bsdf_objects
            ids = ts.texture_bsdf
            for name, row in stable_names(ts.model.textures).items():
                if row not in ids:
                    continue
                obj = objs[ids[row]]
                own = mi.traverse(obj)
                tex = ts.model.textures[row]
                refl = [k for k in own.keys() if k.endswith("reflectance.value") and "specular" not in k]
                keys = {}
                if refl:
                    keys[f"texture.{name}.color"] = C3(tex.color)
                if "opacity.value" in own.keys():
                    keys[f"texture.{name}.opacity"] = F1(tex.opacity)
                if not keys:
                    continue

                def apply(name=name, obj=obj, refl=tuple(refl), kd=float(tex.diffuse)):
                    out = []
                    if f"texture.{name}.color" in self._make:
                        c = mi.Color3f(self._var(f"texture.{name}.color")) * kd
                        out += [(obj, k, c) for k in refl]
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
