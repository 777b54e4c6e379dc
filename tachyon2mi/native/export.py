"""``--export scene.xml``: the native scene as Mitsuba XML, meshes as PLY files beside it.

The XML is written by Mitsuba's own writer (``mi.parser.parse_dict`` +
``mi.parser.write_file``; mitsuba-notes §9). Python-built meshes go through
``mesh.write_ply`` and are referenced as ``ply`` shapes (file names relative to the XML,
which ``mi.load_file`` resolves against the XML's folder).

With the default options the file names only plugins that ship with Mitsuba, so
``mi.load_file`` and Mitsuba's command-line renderer load it as it is. With
``materials="tachyon"`` or ``lights="tachyon"`` the XML names the registered plugins
(``tachyon_look``, ``tachyon_point``, ``tachyon_directional``) and starts with a comment
saying what to import first (``import tachyon2mi.native.plugins as p; p.register()``); a
second file ``<name>.builtin.xml`` beside it replaces each by its nearest built-in (with
a warning) for Mitsuba's command-line renderer. With ``sensor="tachyon"`` the registered
sensor ``tachyon_camera`` is named the same way (``import tachyon2mi.native.sensors as s;
s.register()``).
"""
from __future__ import annotations

import os
import sys
import tempfile
from typing import Dict, List

import numpy as np

from ..errors import SceneError

BUILTIN_NEAREST = {
    # registered plugin -> (built-in of the same class, what the substitute changes)
    "tachyon_look": "the physical BSDF of the same texture (materials='physical')",
    "tachyon_point": "a built-in point/spot light (1/d² falloff, intensity matched at the scene centre)",
    "tachyon_directional": "a built-in directional light",
    "tachyon_clip": "the unclipped BSDF (triangle meshes are cut exactly, other shapes drawn whole)",
    "tachyon_camera": "the nearest built-in sensor (perspective with square pixels, thinlens)",
}
REGISTERED = tuple(BUILTIN_NEAREST)


def _registered_in(v) -> List[str]:
    """The registered plugin types named anywhere inside the dict ``v``."""
    if not isinstance(v, dict):
        return []
    out = [v["type"]] if v.get("type") in REGISTERED else []
    for x in v.values():
        out += _registered_in(x)
    return out

# what to import before mi.load_file, per registered plugin
IMPORTS = {"tachyon_camera": "import tachyon2mi.native.sensors as s; s.register()"}
PLUGINS_IMPORT = "import tachyon2mi.native.plugins as p; p.register()"


def _placeholder(d: dict, kind: str) -> dict:
    """A built-in stand-in of the same object class, so Mitsuba's writer knows the XML tag;
    its type is renamed in the text afterwards."""
    if kind == "sensor":
        # a perspective with the same frame, film and sampler; its type and the sensor's own
        # properties are put in afterwards (:func:`_sensor_element`)
        return {"type": "perspective", **{k: d[k] for k in ("to_world", "film", "sampler", "medium") if k in d}}
    return {"type": {"bsdf": "diffuse", "emitter": "point", "texture": "checkerboard"}[kind]}


def _sensor_element(text: str, cid: str, ptype: str, body: dict) -> str:
    """Rename the placeholder sensor's type and add the registered sensor's scalar
    properties after its opening tag (the frame, film and sampler stay as written)."""
    import re
    m = re.search(rf'<sensor type="perspective" (?:id|name)="{re.escape(cid)}"[^>]*>', text)
    if m is None:
        raise SceneError(f"export: cannot find sensor '{cid}' in the written XML")
    indent = text[text.rfind("\n", 0, m.start()) + 1:m.start()] + "    "
    props = [_value_xml(k, v) for k, v in body.items()
             if k not in ("type", "to_world", "film", "sampler", "medium")]
    head = m.group(0).replace('type="perspective"', f'type="{ptype}"', 1)
    return text[:m.start()] + head + "".join("\n" + indent + p for p in props) + text[m.end():]


def _write_xml(d: dict, path: str, custom: Dict[str, tuple]) -> None:
    """Mitsuba's writer; ``custom``: id -> (kind, plugin type, dict) written by hand."""
    import mitsuba as mi
    dd = dict(d)
    for cid, (kind, _, _) in custom.items():
        dd[cid] = _placeholder(dd[cid], kind)
    state = mi.parser.parse_dict(mi.parser.ParserConfig(mi.variant()), dd)
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(suffix=".xml", dir=folder)
    os.close(fd)
    try:
        mi.parser.write_file(state, tmp)
        text = _sensor_matrix(open(tmp, encoding="utf-8").read(), d.get("sensor"))
        for cid, (kind, ptype, body) in custom.items():
            if kind == "sensor":
                text = _sensor_element(text, cid, ptype, body)
            else:
                text = _replace_element(text, kind, cid, _element(kind, ptype, cid, body))
        if custom:
            names = sorted({n for v in custom.values() for n in _registered_in(v[2])})
            imports = sorted({IMPORTS.get(n, PLUGINS_IMPORT) for n in names})
            head = ("<!-- This scene names plugins registered from Python ("
                    + ", ".join(names) + "). Before mi.load_file: "
                    + "; ".join(imports) + " -->\n")
            i = text.index("<scene")
            text = text[:i] + head + text[i:]
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
        um = os.umask(0)
        os.umask(um)
        os.chmod(tmp, 0o666 & ~um)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _sensor_matrix(text: str, sensor) -> str:
    """The sensor's ``to_world`` as its full matrix. Mitsuba 3.9's writer decomposes it
    into scale/rotate/translate, and for the mirrored look-at of a pitched camera (x axis
    negated, camera.py) writes a uniform ``<scale value="-1"/>`` that reads back as a
    different matrix (the exported scene then renders empty)."""
    import re
    if not isinstance(sensor, dict) or "to_world" not in sensor:
        return text
    m = np.array(sensor["to_world"].matrix, np.float64).reshape(4, 4)
    vals = " ".join(repr(float(x)) for x in m.ravel())
    pat = re.compile(r'(<sensor\b[^>]*>.*?<transform name="to_world">)(.*?)(</transform>)', re.S)
    return pat.sub(lambda mm: mm.group(1) + f'\n            <matrix value="{vals}"/>\n        ' + mm.group(3),
                   text, count=1)


def _replace_element(text: str, kind: str, cid: str, new: str) -> str:
    """Replace the top-level ``<kind ... id="cid" ...>...</kind>`` (or self-closing) element."""
    import re
    m = re.search(rf'<{kind}\b[^>]*\b(?:id|name)="{re.escape(cid)}"[^>]*?(/>|>)', text)
    if m is None:
        raise SceneError(f"export: cannot find {kind} '{cid}' in the written XML")
    start = m.start()
    if m.group(1) == "/>":
        end = m.end()
    else:
        depth, pos = 1, m.end()
        pat = re.compile(rf"<{kind}\b[^>]*?(/?)>|</{kind}>")
        while depth:
            mm = pat.search(text, pos)
            if mm.group(0).startswith("</"):
                depth -= 1
            elif mm.group(1) != "/":
                depth += 1
            pos = mm.end()
        end = pos
    indent = text[text.rfind("\n", 0, start) + 1:start]
    return text[:start] + new.replace("\n", "\n" + indent) + text[end:]


def _value_xml(name: str, v) -> str:
    if isinstance(v, bool):
        return f'<boolean name="{name}" value="{str(v).lower()}"/>'
    if isinstance(v, (int, np.integer)):
        return f'<integer name="{name}" value="{int(v)}"/>'
    if isinstance(v, (float, np.floating)):
        return f'<float name="{name}" value="{float(v)!r}"/>'
    if isinstance(v, str):
        return f'<string name="{name}" value="{v}"/>'
    if isinstance(v, dict) and v.get("type") == "rgb":
        return f'<rgb name="{name}" value="{", ".join(repr(float(x)) for x in v["value"])}"/>'
    if isinstance(v, (list, tuple)) and len(v) == 3:
        return f'<vector name="{name}" x="{float(v[0])!r}" y="{float(v[1])!r}" z="{float(v[2])!r}"/>'
    raise SceneError(f"export: cannot write property {name}={v!r}")


def _element(kind: str, ptype: str, cid: str, body: dict, attr: str = "id") -> str:
    """A plugin element written by hand; nested plugins (a ``mask``'s ``bsdf`` and
    ``opacity``, a ``mesh_attribute`` colour) and references are written inside it."""
    lines = [f'<{kind} type="{ptype}" {attr}="{cid}">']
    for k, v in body.items():
        if k == "type":
            continue
        if isinstance(v, dict) and v.get("type") == "ref":
            lines.append(f'    <ref name="{k}" id="{v["id"]}"/>')
        elif isinstance(v, dict) and v.get("type") not in (None, "rgb"):
            sub = _element("bsdf" if k.startswith("bsdf") else "texture", v["type"], k, v, "name")
            lines.append("    " + sub.replace("\n", "\n    "))
        else:
            lines.append("    " + _value_xml(k, v))
    lines.append(f"</{kind}>")
    return "\n".join(lines)


def _meshes_as_ply(built, path: str, d: dict) -> List[str]:
    stem = os.path.splitext(os.path.basename(path))[0]
    folder = os.path.dirname(os.path.abspath(path))
    files = []
    for k, (m, ref) in built.meshes.items():
        name = f"{stem}.{k}.ply"
        m.write_ply(os.path.join(folder, name))
        files.append(os.path.join(folder, name))
        d[k] = {"type": "ply", "filename": name, "bsdf": ref, "face_normals": not m.has_vertex_normals()}
    return files


def _grids_as_vol(path: str, d: dict) -> List[str]:
    """Grid textures (image and checker TEXFUNCs, :mod:`.materials`) hold their data in
    memory: write each as ``<stem>.grid<k>.vol`` (Mitsuba's volume format) and name the
    file instead. Rebuilds the dicts on the way (the built scene's own stay as they are)."""
    import mitsuba as mi
    stem = os.path.splitext(os.path.basename(path))[0]
    folder = os.path.dirname(os.path.abspath(path))
    files: List[str] = []
    done: Dict[int, str] = {}

    def walk(v):
        if not isinstance(v, dict):
            return v
        v = {k: walk(x) for k, x in v.items()}
        if v.get("type") == "gridvolume" and ("data" in v or "grid" in v):
            # "data": a texture's tensor; "grid": a SCALARVOL medium's mi.VolumeGrid
            data = v.pop("data") if "data" in v else v.pop("grid")
            name = done.get(id(data))
            if name is None:
                name = f"{stem}.grid{len(done)}.vol"
                grid = data if isinstance(data, mi.VolumeGrid) else mi.VolumeGrid(np.asarray(data, np.float32))
                grid.write(os.path.join(folder, name))
                files.append(os.path.join(folder, name))
                done[id(data)] = name
            v["filename"] = name
        return v
    for k in list(d):
        if isinstance(d[k], dict):
            d[k] = walk(d[k])
    return files


def _curves_as_files(built, path: str, d: dict) -> List[str]:
    """Each many-sphere ``linearcurve`` (:mod:`.sphere_groups`) as Mitsuba's curve text file
    beside the XML: the same control points the in-process scene holds. The curve file format
    has no per-segment colour, so a curve whose colour is per segment is written as one file
    per texture, each with that texture's own BSDF."""
    from .materials import physical_bsdf
    from .spheres import write_curve_file
    stem = os.path.splitext(os.path.basename(path))[0]
    folder = os.path.dirname(os.path.abspath(path))
    files = []
    for bid in getattr(built, "curve_bsdfs", {}):
        d.pop(bid, None)
    for g in getattr(built, "curves", ()):
        if g.colors is None:
            parts = [(g.key, slice(None), {"type": "ref", "id": g.bsdf_id})]
        else:
            parts = [(f"{g.key}_t{t}", g.textures == t, physical_bsdf(built.scene.textures[int(t)]))
                     for t in np.unique(g.textures)]
        for key, sel, bsdf in parts:
            name = f"{stem}.{key}.txt"
            target = os.path.join(folder, name)
            write_curve_file(target, g.centers[sel], g.radii[sel])
            files.append(target)
            d[key] = {"type": "linearcurve", "filename": name, "bsdf": bsdf}
    return files


def _cut_meshes(built, alt: str, d2: dict, warn) -> List[str]:
    """For the built-in file: triangle meshes in clip groups cut exactly to their planes
    (PLY files ``<stem>.<key>.ply`` beside it), so only the analytic shapes of clip groups
    are drawn whole there."""
    from . import clipping
    stem = os.path.splitext(os.path.basename(alt))[0]
    folder = os.path.dirname(os.path.abspath(alt))
    files = []
    for k, (m, ref) in built.meshes.items():
        planes = clipping.planes_of(built.bsdfs.get(ref["id"], {}))
        if planes is None:
            continue
        cut = clipping.clipped_mesh(m, planes, k)
        if cut is None:
            d2.pop(k, None)
            continue
        name = f"{stem}.{k}.ply"
        cut.write_ply(os.path.join(folder, name))
        files.append(os.path.join(folder, name))
        d2[k] = {"type": "ply", "filename": name, "bsdf": ref, "face_normals": not cut.has_vertex_normals()}
    if files and warn is not None:
        warn(f"export: {os.path.basename(alt)} cuts {len(files)} triangle mesh(es) of clip groups exactly", None)
    return files


def _bonds_as_files(built, path: str, d: dict) -> List[str]:
    """Bond curves (:mod:`.bonds`) as ``linearcurve`` text files beside the XML."""
    from .bonds import write_curve_file
    stem = os.path.splitext(os.path.basename(path))[0]
    folder = os.path.dirname(os.path.abspath(path))
    c = built.scene.geometry.cylinders
    files = []
    for k, (idx, ref) in built.bond_curves.items():
        name = f"{stem}.{k}.txt"
        write_curve_file(os.path.join(folder, name), c.base[idx], c.apex[idx], c.radius[idx])
        files.append(os.path.join(folder, name))
        d[k] = {"type": "linearcurve", "filename": name, "bsdf": ref}
    return files


def export(built, path: str, integrator=None, warn=None) -> List[str]:
    """Write ``built`` (a :class:`~.compiler.Built`) as XML at ``path``; returns the files
    written."""
    path = os.fspath(path)
    if not path.lower().endswith(".xml"):
        raise SceneError("export: the file name must end in .xml", file=path)
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise SceneError("export: the folder does not exist", file=path)
    from . import clipping
    d = built.abstract_dict(integrator)
    files = _meshes_as_ply(built, path, d) + _curves_as_files(built, path, d) + _bonds_as_files(built, path, d)
    files += _grids_as_vol(path, d)
    main = dict(d)
    clips = clipping.hoist_textures(main)        # top-level clip_<k> textures, referenced
    main.update(clips)
    custom = {}
    for k, v in list(main.items()):
        names = _registered_in(v) if isinstance(v, dict) and k != "type" else []
        if names:
            kind = "sensor" if k == "sensor" else "texture" if k in clips else "bsdf" if k in built.bsdfs else "emitter"
            custom[k] = (kind, v["type"], v)
    _write_xml(main, path, custom)
    files.insert(0, path)
    replaced = [k for k, v in d.items() if k != "type" and _registered_in(v)]
    if replaced:
        alt = os.path.splitext(path)[0] + ".builtin.xml"
        d2 = dict(d)
        files += _cut_meshes(built, alt, d2, warn)
        for k in replaced:
            d2[k] = built.nearest_builtin(k)
            if warn is not None:
                for ptype in sorted(set(_registered_in(d[k]))):
                    warn(f"export: {os.path.basename(alt)} replaces {ptype} in '{k}' by {BUILTIN_NEAREST[ptype]}",
                         None)
        _write_xml(d2, alt, {})
        files.insert(1, alt)
    return files


def export_command(args, ov, opts, verbose) -> int:
    """The CLI's ``--export`` (one scene)."""
    from ..errors import WarningSink
    from ..overrides import apply
    from ..parser import parse
    from ..render import select_variant
    from .compiler import NativeOptions, build
    if len(args.scenes) != 1:
        raise SceneError("--export takes exactly one scene")
    target = args.get("export")
    sink = WarningSink(echo=sys.stderr)
    scene = apply(parse(args.scenes[0], warn=sink), ov)
    select_variant(opts.variant)
    nopts = NativeOptions(materials=opts.materials, lights=opts.lights, spp=opts.spp,
                          sensor=opts.sensor).check()
    w = sink.warn
    b = build(scene, nopts, w)
    integ = {"type": opts.integrator} if opts.integrator else None
    files = export(b, target, integ, w)
    if verbose is not False:
        print(f"{args.scenes[0]} -> " + ", ".join(files), file=sys.stderr)
    return 0
