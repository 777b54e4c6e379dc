"""The ``--check`` report: what a parsed scene contains, from the model alone.

Imports no Mitsuba or Dr.Jit (``--check`` must stay fast).  :func:`summary` returns a
dict (tests and tools read it), :func:`format_summary` the aligned text the CLI prints.
"""
from __future__ import annotations

import dataclasses
from typing import Optional


from .model import DirectionalLight, PointLight, Scene


def _num(x) -> str:
    x = float(x)
    return str(int(x)) if x.is_integer() and abs(x) < 1e15 else f"{x:.6g}"


def _vec(v) -> str:
    return "(" + ", ".join(_num(c) for c in v) + ")"


def _texture_key(t):
    # Two textures are "the same" if they shade the same: name and location do not count.
    d = dataclasses.asdict(t)
    d.pop("name", None)
    d.pop("loc", None)
    return tuple(sorted((k, str(v)) for k, v in d.items()))


def summary(scene: Scene, warnings=None) -> dict:
    """Facts about ``scene`` as plain values (``warnings`` defaults to the scene's)."""
    cam = scene.camera
    warns = list(scene.warnings if warnings is None else warnings)
    user_textures = scene.textures[1:]       # index 0 is the built-in default (model.py)
    counts = {k: v for k, v in scene.primitive_counts().items() if v}
    point = [l for l in scene.lights if isinstance(l, PointLight) and not l.is_spot]
    spot = [l for l in scene.lights if isinstance(l, PointLight) and l.is_spot]
    bbox = scene.bounding_box()
    st = scene.settings
    return {
        "path": scene.path,
        "resolution": tuple(int(v) for v in scene.resolution),
        "camera": {
            "projection": cam.projection, "zoom": cam.zoom, "aspect": cam.aspect,
            "antialiasing": cam.antialiasing, "samples": cam.antialiasing + 1,
            "raydepth": cam.raydepth, "center": cam.center, "viewdir": cam.viewdir,
            "updir": cam.updir, "frustum": cam.frustum, "aperture": cam.aperture,
        },
        "primitives": counts,
        "objects": scene.object_count(),
        "textures": {
            "count": len(user_textures),
            "distinct": len({_texture_key(t) for t in user_textures}),
            "texfuncs": sorted({t.texfunc for t in user_textures}),
            "images": len(scene.images),
        },
        "lights": {"point": len(point), "spot": len(spot),
                   "directional": sum(isinstance(l, DirectionalLight) for l in scene.lights)},
        "bbox": None if bbox is None else (tuple(float(v) for v in bbox[0]),
                                           tuple(float(v) for v in bbox[1])),
        "shading": {"mode": st.shader_mode, "highlight": st.highlight,
                    "trans_vmd": st.trans_vmd, "trans_raster3d": st.trans_raster3d,
                    "shadow_filter": st.shadow_filter, "fog": st.fog.mode, "fog_vmd": st.fog_vmd,
                    "ao_samples": st.ao.samples if st.ao else 0, "light_scale": st.light_scale,
                    "normal_fixup": st.normal_fixup},
        "features": sorted(scene.features),
        "warnings": len(warns),
    }


def format_summary(scene: Scene, warnings=None, extra: Optional[dict] = None) -> str:
    """The report as aligned ``key  value`` lines; ``extra`` adds lines at the end."""
    s = summary(scene, warnings)
    c = s["camera"]
    t = s["textures"]
    li = s["lights"]
    sh = s["shading"]
    rows = [
        ("scene", s["path"]),
        ("resolution", "%d x %d" % s["resolution"]),
        ("camera", f"{c['projection']}, zoom {_num(c['zoom'])}, aspect {_num(c['aspect'])}, "
                   f"AA {c['antialiasing']} ({c['samples']} sample{'s' * (c['samples'] != 1)}/pixel), "
                   f"raydepth {c['raydepth']}"),
        ("  center", _vec(c["center"])),
        ("  viewdir", _vec(c["viewdir"])),
        ("  updir", _vec(c["updir"])),
    ]
    if c["frustum"] is not None:
        rows.append(("  frustum", _vec(c["frustum"])))
    prims = ", ".join(f"{k} {v}" for k, v in s["primitives"].items()) or "none"
    rows += [
        ("primitives", prims),
        ("objects", f"{s['objects']} (Tachyon's count: lights + bounded primitives)"),
        ("textures", f"{t['count']} ({t['distinct']} distinct), texfuncs "
                     f"{', '.join(map(str, t['texfuncs'])) or '-'}, images {t['images']}"),
        ("lights", f"{li['point']} point, {li['spot']} spot, {li['directional']} directional"),
        ("bbox", "none" if s["bbox"] is None else f"{_vec(s['bbox'][0])} .. {_vec(s['bbox'][1])}"),
        ("shading", f"{sh['mode']}, highlight {sh['highlight']}, "
                    f"trans {'+'.join(n for n, on in (('vmd', sh['trans_vmd']), ('raster3d', sh['trans_raster3d'])) if on) or 'orig'}, "
                    f"shadow filter {'on' if sh['shadow_filter'] else 'off'}, fog {sh['fog']}"
                    f"{' (vmd)' if sh['fog_vmd'] else ''}, AO samples {sh['ao_samples']}, "
                    f"light scale {_num(sh['light_scale'])}"),
        ("features", ", ".join(s["features"]) or "none"),
        ("warnings", str(s["warnings"])),
    ]
    for k, v in (extra or {}).items():
        rows.append((k, str(v)))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k.ljust(width)}  {v}" for k, v in rows)
