"""Scene-text converters for ``test_conformance_extra.py``, written from the spec alone.

Tachyon 0.99b6 cannot render three of its own example scenes (spec §0): ``space.dat``
and ``tpolytest.dat`` use TPOLYFILE, which is broken in that release (§3.9), and
``texture.dat`` uses an obsolete texture-body syntax.  To compare our renders of them
with the real Tachyon, the reference renders *equivalent copies* written here:

* :func:`expand_tpolyfiles` replaces every ``TPOLYFILE`` statement by the TRI list it
  stands for.  This is an independent implementation of §3.9 and deliberately does not
  use ``tachyon2mi.datafiles`` (the reader under test).
* :func:`old_texfunc_to_099` adds the ``CENTER/ROTATE/SCALE`` triple (and an image name
  for the image-map functions) that the 0.99 grammar requires after ``TEXFUNC n``.
* :func:`set_sampling` edits the sample counts of a scene (ANTIALIASING, AO SAMPLES) for
  converged references.

Everything works on the scene *text* and keeps all other bytes as they are.
"""
from __future__ import annotations

import math
import os
import re
from typing import Iterator, List, Optional, Tuple

import numpy as np

# Statement keywords that can follow a texture body at the top level (spec §3); an
# inline TEXTURE body ends where the next one of them starts.
STATEMENTS = {
    "END_SCENE", "TEXDEF", "TEXALIAS", "IMAGEDEF", "BACKGROUND", "BACKGROUND_GRADIENT",
    "FOG", "CAMERA", "SHADER_MODE", "LIGHT", "DIRECTIONAL_LIGHT", "SPOTLIGHT",
    "SKY_SPHERE", "SKY_ORTHO_PLANE", "SPHERE", "PLANE", "RING", "BOX", "TRI", "STRI",
    "VCSTRI", "CYLINDER", "FCYLINDER", "POLYCYLINDER", "SCALARVOL", "SCAPE", "TPOLYFILE",
    "VERTEXARRAY", "START_CLIPGROUP", "END_CLIPGROUP", "INCLUDE", "MGFFILE",
}

PI_TACHYON = 3.1415926          # the constant Tachyon's degree-to-radian conversion uses


def _tokens(text: str) -> List[Tuple[str, int, int]]:
    """(token, start, end) for every whitespace-separated word, '#' comments dropped."""
    out = []
    for m in re.finditer(r"\S+", text):
        out.append((m.group(0), m.start(), m.end()))
    # drop '# ...' comments (a token that is exactly '#' ends its line, spec §2)
    res, skip_line_end = [], -1
    for tok, s, e in out:
        if s < skip_line_end:
            continue
        if tok == "#":
            nl = text.find("\n", s)
            skip_line_end = len(text) if nl < 0 else nl
            continue
        res.append((tok, s, e))
    return res


# --------------------------------------------------------------------------- TPOLYFILE


def rot3d(angles_deg) -> np.ndarray:
    """The 3×3 matrix of TPOLYFILE's ROT (x, y, z angles in degrees), applied as R @ v.

    From the description of Tachyon's InitRot3d (documented in tachyon2mi/datafiles.py):
    the first two rows are those of Rz(c)·Ry(b)·Rx(a); the third row is
    (sin b, sin a·cos b, cos a·cos b), i.e. +sin b in the corner where a proper rotation
    has −sin b.
    """
    a, b, c = (float(np.float32(v)) * PI_TACHYON / 180.0 for v in angles_deg)
    rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    rz = np.array([[math.cos(c), -math.sin(c), 0], [math.sin(c), math.cos(c), 0], [0, 0, 1]])
    m = rz @ ry @ rx
    m[2] = [math.sin(b), math.sin(a) * math.cos(b), math.cos(a) * math.cos(b)]
    return m


def read_tpoly_records(path: str) -> np.ndarray:
    """The raw triangles of a tpoly file: (N, 3, 3) float32 values.

    The file is a stream of records ``3 x y z x y z x y z``; reading stops at the first
    count that is not 3 or at the end of the file (spec §3.9).
    """
    with open(path, "r", errors="replace") as fh:
        words = fh.read().split()
    tris = []
    i = 0
    while i < len(words):
        try:
            n = int(words[i])
        except ValueError:
            break
        if n != 3 or i + 10 > len(words):
            break
        tris.append([float(w) for w in words[i + 1:i + 10]])
        i += 10
    return np.asarray(tris, dtype=np.float32).reshape(-1, 3, 3)


def tpoly_triangles(path: str, scale, rot, center) -> np.ndarray:
    """Transformed triangles (N, 3, 3) in file vertex order v0, v1, v2 (float64):
    each vertex scaled component-wise, rotated by :func:`rot3d`, then translated."""
    v = read_tpoly_records(path).astype(np.float64)
    s = np.asarray(scale, dtype=np.float32).astype(np.float64)
    c = np.asarray(center, dtype=np.float32).astype(np.float64)
    m = rot3d(rot)
    out = np.empty_like(v)
    for k in range(3):
        p = v[:, k, :] * s
        out[:, k, :] = np.einsum("ij,nj->ni", m, p) + c
    return out


def _fmt(x: float) -> str:
    return repr(float(x))


def tri_text(tris: np.ndarray, texture: str) -> str:
    """TRI statements for the triangles, each written with vertices (v1, v0, v2)."""
    lines = []
    for t in tris:
        v0, v1, v2 = t
        lines.append("TRI V0 %s %s %s V1 %s %s %s V2 %s %s %s %s" % (
            *(_fmt(x) for x in v1), *(_fmt(x) for x in v0), *(_fmt(x) for x in v2), texture))
    return "\n".join(lines) + "\n"


def _texture_span(toks, k: int) -> Tuple[int, bool]:
    """Index just past the texture that starts at token ``k``; and whether it is inline."""
    if toks[k][0].upper() != "TEXTURE":
        return k + 1, False
    j = k + 1
    while j < len(toks) and toks[j][0].upper() not in STATEMENTS:
        j += 1
    return j, True


def expand_tpolyfiles(text: str, data_dir: str) -> Tuple[str, int]:
    """The scene text with each TPOLYFILE statement replaced by its TRI list.

    ``data_dir``: the folder the tpoly file names are relative to.  An inline TEXTURE
    body becomes a TEXDEF (named ``tpoly_tex_<k>``) that the TRIs then name.
    Returns (text, number of triangles written).
    """
    toks = _tokens(text)
    pieces, pos, k, ntri, nstat = [], 0, 0, 0, 0
    while k < len(toks):
        if toks[k][0].upper() != "TPOLYFILE":
            k += 1
            continue
        w = [t[0] for t in toks[k:k + 15]]
        if [x.upper() for x in (w[1], w[5], w[9], w[13])] != ["SCALE", "ROT", "CENTER", "FILE"]:
            raise ValueError(f"unexpected TPOLYFILE layout: {' '.join(w)}")
        scale = [float(x) for x in w[2:5]]
        rot = [float(x) for x in w[6:9]]
        center = [float(x) for x in w[10:13]]
        fname = w[14]
        end, inline = _texture_span(toks, k + 15)
        if inline:
            name = f"tpoly_tex_{nstat}"
            body = text[toks[k + 16][1]:toks[end - 1][2]]
            head = f"TEXDEF {name} {body}\n"
        else:
            name = toks[k + 15][0]
            head = ""
        tris = tpoly_triangles(os.path.join(data_dir, fname), scale, rot, center)
        pieces.append(text[pos:toks[k][1]])
        pieces.append(f"# TPOLYFILE {fname}: {len(tris)} triangles\n" + head + tri_text(tris, name))
        pos = toks[end - 1][2]
        ntri += len(tris)
        nstat += 1
        k = end
    pieces.append(text[pos:])
    return "".join(pieces), ntri


# --------------------------------------------------------------------------- old TEXFUNC

TEXFUNC_IMAGE = {7, 8, 9, 10}          # texture functions that take an image name (0.99)
DEFAULT_CRS = "CENTER 0 0 0 ROTATE 0 0 0 SCALE 1 1 1"


def old_texfunc_to_099(text: str, missing_image: str = "no-such-image.ppm") -> Tuple[str, int]:
    """Rewrite ``TEXFUNC n`` bodies of the old syntax into 0.99 syntax.

    Where a non-zero TEXFUNC is not followed by its parameters, insert an image name for
    7..10 (a file that does not exist: Tachyon then uses its 4×4 white stand-in, which is
    what an image map without an image means) and ``CENTER 0 0 0 ROTATE 0 0 0 SCALE 1 1 1``
    (plus unit UAXIS/VAXIS for 9 and 10, WAXIS for 10).  Returns (text, bodies changed).
    """
    toks = _tokens(text)
    pieces, pos, changed = [], 0, 0
    for k, (tok, s, e) in enumerate(toks):
        if tok.upper() != "TEXFUNC" or k + 1 >= len(toks):
            continue
        try:
            fn = int(toks[k + 1][0])
        except ValueError:
            continue
        if fn == 0:
            continue
        nxt = toks[k + 2][0] if k + 2 < len(toks) else ""
        add = []
        if fn in TEXFUNC_IMAGE:
            if nxt.upper() in STATEMENTS or nxt == "":
                add.append(missing_image)
                after = nxt
            else:
                after = toks[k + 3][0] if k + 3 < len(toks) else ""
                if after.upper() == "CENTER":
                    continue
                raise ValueError("image name without CENTER: not handled")
        else:
            if nxt.upper() == "CENTER":
                continue
        add.append(DEFAULT_CRS)
        if fn in (9, 10):
            add.append("UAXIS 1 0 0 VAXIS 0 1 0")
        if fn == 10:
            add.append("WAXIS 0 0 1")
        end = toks[k + 1][2]
        pieces.append(text[pos:end])
        pieces.append(" " + " ".join(add))
        pos = end
        changed += 1
    pieces.append(text[pos:])
    return "".join(pieces), changed


# --------------------------------------------------------------------------- sampling


def set_sampling(text: str, antialiasing: Optional[int] = None,
                 ao_samples: Optional[int] = None) -> str:
    """The text with the camera's ANTIALIASING and the AO block's SAMPLES replaced."""
    if antialiasing is not None:
        text, n = re.subn(r"(?im)^(\s*antialiasing\s+)-?\d+", rf"\g<1>{antialiasing}", text, count=1)
        if n != 1:
            raise ValueError("no ANTIALIASING line")
    if ao_samples is not None:
        m = re.search(r"(?is)ambient_occlusion\b.*?\bsamples\s+(\d+)", text)
        if not m:
            raise ValueError("no AMBIENT_OCCLUSION ... SAMPLES")
        text = text[:m.start(1)] + str(ao_samples) + text[m.end(1):]
    return text


def set_camera(text: str, center=None, zoom: Optional[float] = None) -> str:
    """The text with the camera block's CENTER and/or ZOOM replaced (first CAMERA block)."""
    m = re.search(r"(?is)\bcamera\b(.*?)\bend_camera\b", text)
    if not m:
        raise ValueError("no CAMERA ... END_CAMERA block")
    body = m.group(1)
    if zoom is not None:
        body, n = re.subn(r"(?i)(\bzoom\s+)\S+", rf"\g<1>{zoom!r}", body, count=1)
        if n != 1:
            raise ValueError("no ZOOM in the camera block")
    if center is not None:
        c = " ".join(repr(float(v)) for v in center)
        body, n = re.subn(r"(?i)(\bcenter\s+)\S+\s+\S+\s+\S+", lambda mm: mm.group(1) + c, body, count=1)
        if n != 1:
            raise ValueError("no CENTER in the camera block")
    return text[:m.start(1)] + body + text[m.end(1):]


def link_data(src_dir: str, dst_dir: str, names=("imaps", "vol", "tpoly")) -> None:
    """Symlink the scene folder's data folders into ``dst_dir``."""
    for n in names:
        p = os.path.join(src_dir, n)
        if os.path.exists(p) and not os.path.exists(os.path.join(dst_dir, n)):
            os.symlink(p, os.path.join(dst_dir, n))


# --------------------------------------------------------------------------- running both


def run_tachyon(tachyon: str, scene: str, out: str, args=(), timeout: float = 600.0):
    """Tachyon on ``scene`` (run in the scene's folder); a conformance ``Run``."""
    from tachyon2mi import conformance as cf
    cmd = [tachyon, os.path.abspath(scene), "-format", "PPM", "-o", out] + list(args)
    return cf.run_renderer(cmd, os.path.dirname(os.path.abspath(scene)), out, timeout, tachyon=True)


def run_ours(scene: str, out: str, args=(), timeout: float = 600.0):
    """``python -m tachyon2mi`` on ``scene`` (run in the scene's folder), with --stats."""
    import sys
    from tachyon2mi import conformance as cf
    cmd = [sys.executable, "-m", "tachyon2mi", os.path.abspath(scene), "-o", out, "-format", "PPM",
           "--stats", "--no-progress"] + list(args)
    return cf.run_renderer(cmd, os.path.dirname(os.path.abspath(scene)), out, timeout,
                           tachyon=False, env=cf._package_env())


def check_pair(tachyon: str, ref_scene: str, our_scene: str, work: str, args=(),
               antialiased: bool = False, background=None) -> dict:
    """Tachyon renders ``ref_scene``, we render ``our_scene`` (both with ``args``);
    compare with the conformance bounds.  For antialiased scenes Tachyon's noise floor
    (-numthreads 1 against 2) is measured on ``ref_scene``.  Returns a result row."""
    from tachyon2mi import conformance as cf
    ref = run_tachyon(tachyon, ref_scene, os.path.join(work, "ref.ppm"), args)
    ours = run_ours(our_scene, os.path.join(work, "ours.ppm"), args)
    row = {"tachyon_s": ref.wall_s, "ours_s": ours.wall_s, "reasons": []}
    if ref.error or ours.error:
        row.update(status="error", reasons=[f"tachyon: {ref.error}", f"ours: {ours.error}"])
        return row
    m = cf.compare(ref.image, ours.image, background)
    row.update(m)
    floor = None
    if antialiased:
        one = run_tachyon(tachyon, ref_scene, os.path.join(work, "t1.ppm"), list(args) + ["-numthreads", "1"])
        two = run_tachyon(tachyon, ref_scene, os.path.join(work, "t2.ppm"), list(args) + ["-numthreads", "2"])
        if one.error or two.error:
            row.update(status="error", reasons=[f"floor: {one.error or two.error}"])
            return row
        floor = cf.compare(one.image, two.image, background)
        row["floor_mae"], row["floor_fg_mae"] = floor["mae"], floor["fg_mae"]
    ok, reasons = cf.bounds_ok(m, antialiased, floor)
    row["status"] = "pass" if ok else "fail"
    row["reasons"] = reasons
    row["images"] = (ref.image, ours.image)
    return row


def summary(name: str, row: dict) -> str:
    """The conformance tool's line (with the reasons a case missed its bounds)."""
    from tachyon2mi.conformance import summary_line
    return summary_line(dict(row, scene=name))


def converged_pair(tachyon: str, scene: str, work: str, res=(96, 96), aa: Optional[int] = None,
                   ao_samples: Optional[int] = None, data_dir: Optional[str] = None,
                   ours_args=(), floors: bool = True, camera: Optional[dict] = None) -> dict:
    """Both renderers on a reduced-resolution copy of ``scene`` with raised sample counts.

    The copy (``ANTIALIASING aa``, AO ``SAMPLES ao_samples``) is written to ``work``
    next to symlinks of the scene folder's data.  Tachyon renders it with its default
    thread count and, for the floor, with ``-numthreads 1`` and ``2``; we render it with
    ``--seed 0`` and, for the floor, ``--seed 1``.  Returns mae figures in 1/255 and the
    wall times (first render of each renderer).
    """
    from tachyon2mi import conformance as cf
    os.makedirs(work, exist_ok=True)
    with open(scene, errors="replace") as fh:
        text = fh.read()
    text = set_sampling(text, antialiasing=aa, ao_samples=ao_samples)
    if camera:
        text = set_camera(text, **camera)
    link_data(data_dir or os.path.dirname(os.path.abspath(scene)), work)
    copy = os.path.join(work, os.path.basename(scene))
    with open(copy, "w") as fh:
        fh.write(text)
    args = ["-res", str(res[0]), str(res[1])]
    t2 = run_tachyon(tachyon, copy, os.path.join(work, "t2.ppm"), args + ["-numthreads", "2"])
    o0 = run_ours(copy, os.path.join(work, "o0.ppm"), args + ["--seed", "0"] + list(ours_args))
    row = {"tachyon_s": t2.wall_s, "ours_s": o0.wall_s, "ours_render_s": o0.stats.get("render_s")}
    if t2.error or o0.error:
        raise RuntimeError(f"tachyon: {t2.error}; ours: {o0.error}")
    bg = cf.scene_facts(copy, text).background_u8
    m = cf.compare(t2.image, o0.image, bg)
    row["mae"], row["fg_mae"], row["fg_px"] = m["mae"], m["fg_mae"], m["fg_pixels"]
    row["images"] = {"t2": t2.image, "o0": o0.image}
    if floors:
        t1 = run_tachyon(tachyon, copy, os.path.join(work, "t1.ppm"), args + ["-numthreads", "1"])
        o1 = run_ours(copy, os.path.join(work, "o1.ppm"), args + ["--seed", "1"] + list(ours_args))
        if t1.error or o1.error:
            raise RuntimeError(f"tachyon: {t1.error}; ours: {o1.error}")
        ft, fo = cf.compare(t1.image, t2.image, bg), cf.compare(o0.image, o1.image, bg)
        row["floor_tachyon"], row["fg_floor_tachyon"] = ft["mae"], ft["fg_mae"]
        row["floor_ours"], row["fg_floor_ours"] = fo["mae"], fo["fg_mae"]
        row["images"].update(t1=t1.image, o1=o1.image)
    return row
