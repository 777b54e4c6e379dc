"""``python -m tachyon2mi.bench.stability``: where the float32 renderer breaks, measured.

Three groups of cases, each rendered by us and by ``tachyon-nox`` from the *same* scene
text and compared with :func:`tachyon2mi.conformance.compare`:

* **far from the origin** — Tachyon's example scenes with every position (camera CENTER,
  lights, geometry, texture CENTERs, clip planes) moved by 10², 10⁴ and 10⁶ in the file
  text (:func:`translate`).  Both renderers then read the same float32 numbers, so any
  difference is our arithmetic;
* **self-intersection and tiny things** — grazing lights, reflection/refraction rays,
  radius-1e-5 spheres, coincident surfaces, a camera inside a sphere or a box;
* **degenerate input** — RAYDEPTH 0/1/50, ANTIALIASING 1000, OPACITY outside [0, 1],
  Ka+Kd+Ks > 1, zero-area triangles, zero normals, zero radius, UPDIR ∥ VIEWDIR, …
  (rendered by us alone where Tachyon refuses or has no sensible answer).

The script prints one markdown row per case: what happens and the measured error
(``within`` = share of pixels with every channel within 2/255, ``mae`` in 1/255).
``--no-cases`` prints only the first table; ``--write-docs PAGE`` also writes both tables
into PAGE's generated section (:mod:`tachyon2mi.docs_tables`):
``python -m tachyon2mi.bench.stability --write-docs docs/stability.md``.  The tests in
``tests/test_precision.py`` and ``tests/test_stability.py`` use the helpers here.
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

EXAMPLES = "/usr/share/doc/tachyon/examples/scenes"

# --------------------------------------------------------------------------- translator

# keywords followed by one position (three numbers)
POSITION_WORDS = {"CENTER", "BASE", "APEX", "V0", "V1", "V2", "MIN", "MAX"}
# direction of the translation; each offset d moves the scene by d * DIRECTION
DIRECTION = (1.0, 0.7, -0.45)

_TOKEN = re.compile(r"\s+|[^\s]+")


def translate(text: str, d: float, direction: Sequence[float] = DIRECTION) -> str:
    """The scene text with every *position* moved by ``d * direction``.

    Positions: the three numbers after CENTER (camera, lights, spheres, planes, rings,
    cylinders, SCAPE, texture CENTERs), BASE, APEX, V0..V2, MIN/MAX (BOX, SCALARVOL), the
    points of ``POLYCYLINDER POINTS n``, the ``COORDS`` of ``VERTEXARRAY NUMVERTS n``, and
    the plane offsets of ``START_CLIPGROUP NUMPLANES k (a b c d)``: the half-space
    a·p > d moves with the scene when d becomes d + a·t.  Directions, normals, radii and
    colours are left alone; ``#`` comments are copied unchanged.  Keywords are matched
    case-insensitively, as Tachyon does.
    """
    t = [d * float(c) for c in direction]
    parts = _TOKEN.findall(text)
    out: List[str] = []
    i, n = 0, len(parts)

    def next_words(k: int) -> List[int]:
        """Indices of the next k non-space parts after out's current end."""
        nonlocal i
        idx = []
        while len(idx) < k and i < n:
            out.append(parts[i])
            if not parts[i].isspace():
                idx.append(len(out) - 1)
            i += 1
        return idx

    def shift(idx: List[int]) -> None:
        for axis, j in enumerate(idx):
            out[j] = repr(float(out[j]) + t[axis])

    while i < n:
        w = parts[i]
        out.append(w)
        i += 1
        if w.isspace():
            continue
        if w.startswith("#"):               # comment: copy to the end of the line
            while i < n and "\n" not in parts[i]:
                out.append(parts[i])
                i += 1
            continue
        u = w.upper()
        if u in POSITION_WORDS:
            shift(next_words(3))
        elif u == "POLYCYLINDER":
            kw, cnt = next_words(2)
            for _ in range(int(out[cnt])):
                shift(next_words(3))
        elif u == "VERTEXARRAY":
            _, cnt, coords = next_words(3)      # NUMVERTS n COORDS
            for _ in range(int(out[cnt])):
                shift(next_words(3))
        elif u == "START_CLIPGROUP":
            _, cnt = next_words(2)              # NUMPLANES k
            for _ in range(int(out[cnt])):
                a, b, c, dd = next_words(4)
                out[dd] = repr(float(out[dd]) + float(out[a]) * t[0] + float(out[b]) * t[1]
                               + float(out[c]) * t[2])
    return "".join(out)


# --------------------------------------------------------------------------- renderers


@dataclass
class Ours:
    image: Optional[np.ndarray] = None      # float32 linear (H, W, 3), as render() gives it
    u8: Optional[np.ndarray] = None
    stats: dict = field(default_factory=dict)
    warnings: List[str] = field(default_factory=list)
    error: Optional[str] = None             # a SceneError's text (location included)
    seconds: float = 0.0


def render_ours(text: str, base_dir: str = EXAMPLES, res: Optional[Tuple[int, int]] = None,
                **opts) -> Ours:
    """Parse and render ``text`` in this process.  A SceneError/NotSupported becomes
    ``error``; anything else propagates (a crash is a test failure)."""
    from ..errors import SceneError, WarningSink
    from ..imageio import quantize
    from ..options import RenderOptions
    from ..overrides import Overrides, apply
    from ..parser import parse_string
    from ..render import NotSupported, render
    sink = WarningSink()
    r = Ours()
    t0 = time.perf_counter()
    try:
        scene = parse_string(text, base_dir=base_dir, name="<stability>", warn=sink)
        if res is not None:
            scene = apply(scene, Overrides(res=tuple(res)))
        result = render(scene, RenderOptions(progress="off", **opts), warn=sink)
    except (SceneError, NotSupported) as e:
        r.error = str(e)
        r.warnings = [str(w) for w in sink.items]
        r.seconds = time.perf_counter() - t0
        return r
    r.seconds = time.perf_counter() - t0
    r.image = result.image
    r.u8 = quantize(np.clip(result.image, 0.0, 1.0))
    r.stats = dict(result.stats)
    r.warnings = [str(w) for w in sink.items] + [str(w) for w in getattr(scene, "warnings", ())]
    return r


def tachyon_exe() -> Optional[str]:
    return shutil.which("tachyon-nox")


def render_tachyon(text: str, base_dir: str = EXAMPLES, res: Optional[Tuple[int, int]] = None,
                   args: Sequence[str] = (), timeout: float = 300) -> Tuple[Optional[np.ndarray], str]:
    """tachyon-nox's 8-bit image of ``text`` (None if it rendered nothing) and its log.
    It runs in ``base_dir`` so that relative data files resolve as for the original."""
    from ..imageio import read_image_any
    exe = tachyon_exe()
    if exe is None:
        return None, "tachyon-nox not found"
    with tempfile.TemporaryDirectory(prefix="t2mi-stab-") as work:
        scene = os.path.join(work, "scene.dat")
        out = os.path.join(work, "ref.ppm")
        with open(scene, "w") as fh:
            fh.write(text)
        cmd = [exe, scene, "-format", "PPM", "-o", out] + list(args)
        if res is not None:
            cmd += ["-res", str(res[0]), str(res[1])]
        try:
            p = subprocess.run(cmd, cwd=base_dir if os.path.isdir(base_dir) else work,
                               capture_output=True, text=True, errors="replace", timeout=timeout)
        except subprocess.TimeoutExpired:
            return None, f"timed out after {timeout} s"
        log = p.stdout + p.stderr
        if not os.path.exists(out):
            return None, log
        try:
            img = read_image_any(out)
        except (OSError, ValueError) as e:    # e.g. the empty PPM of RESOLUTION 0 0
            return None, f"{log}\nunreadable output: {e}"
        return np.ascontiguousarray(img[..., :3]), log


def background_u8(text: str):
    from ..imageio import quantize
    m = re.search(r"(?:^|\s)BACKGROUND\s+(\S+)\s+(\S+)\s+(\S+)", text, re.IGNORECASE)
    if not m:
        return (0, 0, 0)
    return tuple(int(x) for x in quantize(np.array([float(v) for v in m.groups()])))


def compare_text(text: str, res: Optional[Tuple[int, int]], base_dir: str = EXAMPLES,
                 args: Sequence[str] = (), **opts) -> dict:
    """Render ``text`` with both renderers and compare (conformance metrics), plus
    ``within4`` (share of pixels within 4/255) and our stats."""
    from ..conformance import compare
    ours = render_ours(text, base_dir, res, **opts)
    row = {"ours_s": round(ours.seconds, 3), "stats": ours.stats, "ours_error": ours.error,
           "warnings": ours.warnings, "image": ours.image}
    if ours.error is not None:          # refused: Tachyon's try could take minutes (huge sizes)
        return row
    ref, log = render_tachyon(text, base_dir, res, args)
    if ref is None:
        row["ref_error"] = None if ref is not None else log[-300:]
        return row
    m = compare(ref, ours.u8, background_u8(text))
    e = np.abs(ours.u8.astype(np.int16) - ref.astype(np.int16)).max(axis=2)
    m["within4"] = float(np.mean(e <= 4))
    row.update(m)
    return row


# --------------------------------------------------------------------------- cases

PRECISION_SCENES = ["balls", "teapot", "dna", "lattice", "spotlight", "transtest", "820spheres", "tetra"]
OFFSETS = [1e2, 1e4, 1e6]
PRECISION_RES = (96, 96)


def read_example(name: str) -> str:
    with open(os.path.join(EXAMPLES, name + ".dat"), errors="replace") as fh:
        return fh.read()


def precision_case(name: str, d: float) -> str:
    """The row name of scene ``name`` moved by ``d`` (0: at its own origin)."""
    return f"{name} +{d:.0e}" if d else f"{name} (origin)"


def precision_row(name: str, d: float, res=PRECISION_RES) -> dict:
    text = read_example(name)
    if d:
        text = translate(text, d)
    row = compare_text(text, res)
    row.update(case=precision_case(name, d), scene=name, offset=d)
    return row



def scene(body: str, res=(48, 48), camera: str = "", raydepth: int = 6, aa: int = 0,
          center="0 0 -5", viewdir="0 0 1", updir="0 1 0", zoom="1.0",
          light: str = "LIGHT CENTER 4 6 -8 RAD 0.1 COLOR 1 1 1",
          background: str = "BACKGROUND 0.1 0.2 0.3") -> str:
    """A small complete scene around ``body``."""
    cam = camera or (f"CAMERA ZOOM {zoom} ASPECTRATIO 1.0 ANTIALIASING {aa} RAYDEPTH {raydepth}\n"
                     f"  CENTER {center} VIEWDIR {viewdir} UPDIR {updir}\nEND_CAMERA")
    return (f"BEGIN_SCENE\nRESOLUTION {res[0]} {res[1]}\n{cam}\n{background}\n{light}\n"
            f"TEXDEF m AMBIENT 0.1 DIFFUSE 0.7 SPECULAR 0.0 OPACITY 1.0 PHONG PLASTIC 0.5 PHONG_SIZE 40 "
            f"COLOR 0.9 0.6 0.3 TEXFUNC 0\n"
            f"TEXDEF mirror AMBIENT 0.0 DIFFUSE 0.3 SPECULAR 0.7 OPACITY 1.0 COLOR 0.8 0.8 0.9 TEXFUNC 0\n"
            f"TEXDEF glass AMBIENT 0.0 DIFFUSE 0.2 SPECULAR 0.3 OPACITY 0.4 COLOR 0.5 0.9 0.6 TEXFUNC 0\n"
            f"TEXDEF blue AMBIENT 0.1 DIFFUSE 0.8 SPECULAR 0.0 OPACITY 1.0 COLOR 0.2 0.3 1.0 TEXFUNC 0\n"
            f"{body}\nEND_SCENE\n")


def tex(ka=0.1, kd=0.7, ks=0.0, op=1.0, color="0.9 0.6 0.3") -> str:
    return (f"TEXTURE AMBIENT {ka} DIFFUSE {kd} SPECULAR {ks} OPACITY {op} COLOR {color} TEXFUNC 0")


FLOOR = "PLANE CENTER 0 -1 0 NORMAL 0 1 0 m"
# a reflective and transparent ray tree: mirror sphere, glass sphere, blue sphere, floor
TREE = (f"{FLOOR}\nSPHERE CENTER -0.8 0 0 RAD 0.9 mirror\nSPHERE CENTER 0.8 0 -0.5 RAD 0.8 glass\n"
        f"SPHERE CENTER 0.3 0.2 2 RAD 0.9 blue")


def _null2_inside() -> str:
    """null2.dat (35,244 coincident r=0.001 spheres in an r=0.1 one) with the camera and a
    small light moved inside the outer sphere, so that the tiny spheres fill the view."""
    try:
        t = read_example("null2")
    except OSError:
        return ""
    return (t.replace("CENTER 0.0 0.0 -15.0", "CENTER 0.0 0.0 -0.05")
             .replace("CENTER 0.0 0.0 -20.0", "CENTER 0.03 0.02 -0.06").replace("RAD     0.2", "RAD 0.002"))


@dataclass
class Case:
    """One stability case.

    kind ``compare``: rendered by both, compared (``res`` None: the scene's own size);
    ``render``: must render (finite, no refusal); compared with Tachyon too, for the table;
    ``error``: must be refused with a SceneError that names the line and column.
    ``opts``: RenderOptions fields for our render (e.g. ``max_memory``).
    """
    text: str
    kind: str
    what: str = ""                         # what happens (for the table)
    opts: dict = field(default_factory=dict)
    res: Optional[Tuple[int, int]] = None


CASES: Dict[str, Case] = {
    # --- self-intersection and tiny things
    "grazing point light on a plane and spheres": Case(scene(
        f"{FLOOR}\nSPHERE CENTER 0 -0.3 0 RAD 0.7 m\nSPHERE CENTER 1.5 -0.6 1 RAD 0.4 blue",
        light="LIGHT CENTER 200 -0.95 5 RAD 0.1 COLOR 1 1 1", center="0 1.5 -5", viewdir="0 -0.35 1"),
        "compare", "no acne"),
    "grazing directional light, large triangles and an STRI": Case(scene(
        "TRI V0 -50 -1 -50 V1 50 -1 -50 V2 0 -1 80 m\nTRI V0 -3 -1 2 V1 3 -1 2 V2 0 2.5 2.2 blue\n"
        "STRI V0 -2 -1 0 V1 2 -1 0 V2 0 1 0.3 N0 0 0.2 -1 N1 0 0.2 -1 N2 0 1 -0.3 m",
        light="DIRECTIONAL_LIGHT DIRECTION -1 -0.01 0.2 COLOR 1 1 1", center="0 1 -6", viewdir="0 -0.2 1"),
        "compare", "no acne"),
    "BOX lit from the front": Case(scene("BOX MIN -3 -1 3 MAX 3 3 3.5 m", raydepth=0),
                                   "compare", "matches: boxes are proxies solved by Tachyon's slab test in double"),
    "reflection and transmission rays (RAYDEPTH 8)": Case(scene(TREE, raydepth=8), "compare",
                                                          "matches"),
    "mirror BOX behind the ray tree": Case(scene(TREE + "\nBOX MIN -3 -0.5 3 MAX 3 3 3.5 mirror",
                                                 raydepth=8), "compare", "matches but for 8 px on one row of the reflection"),
    "spheres of radius 1e-5 seen from 4e-5": Case(scene(
        "SPHERE CENTER 0 0 0 RAD 0.00001 m\nSPHERE CENTER 0.000012 0.000005 0.00002 RAD 0.000004 blue\n"
        "PLANE CENTER 0 0 0.00004 NORMAL 0 0 -1 m", center="0 0 -0.00004",
        light="LIGHT CENTER 0.00003 0.00005 -0.00006 RAD 0.000001 COLOR 1 1 1"), "compare", "matches"),
    "radius-1e-5 sphere at the origin of a scene (as in island.dat)": Case(scene(
        "SPHERE CENTER 0 0 0 RAD 0.00001 m\n" + FLOOR + "\nSPHERE CENTER 0 0 1 RAD 0.5 blue",
        center="0 0 -3"), "compare", "matches"),
    "null2.dat as is": Case(read_example("null2") if os.path.isdir(EXAMPLES) else "", "compare", "matches"),
    "null2.dat, camera inside the outer sphere": Case(_null2_inside(), "compare", "matches", res=(64, 64)),
    "coincident spheres (m m m blue m)": Case(scene(
        "SPHERE CENTER 0 0 0 RAD 0.6 m\n" * 3 + "SPHERE CENTER 0 0 0 RAD 0.6 blue\nSPHERE CENTER 0 0 0 RAD 0.6 m\n"
        "SPHERE CENTER 1 0.5 0 RAD 0.4 m\nSPHERE CENTER 1 0.5 0 RAD 0.4 blue"), "compare",
        "the last one declared wins, as Tachyon (earlier identical copies are dropped)"),
    "coincident planes": Case(scene(
        "PLANE CENTER 0 -1 0 NORMAL 0 1 0 m\nPLANE CENTER 0 -1 0 NORMAL 0 1 0 blue"), "compare",
        "the last one declared wins, as Tachyon"),
    "coincident triangles": Case(scene(
        "TRI V0 -1 -0.8 0 V1 1 -0.8 0 V2 0 0.8 0 m\nTRI V0 -1 -0.8 0 V1 1 -0.8 0 V2 0 0.8 0 blue"), "compare",
        "the last one declared wins, as Tachyon (earlier identical copies are dropped)"),
    "coincident transparent spheres": Case(scene(
        f"{FLOOR}\nSPHERE CENTER 0 0 0 RAD 0.7 glass\nSPHERE CENTER 0 0 0 RAD 0.7 {tex(op=0.5, color='0.2 0.3 1.0')}"),
        "compare", "the last one declared is seen, both filter shadows, as Tachyon"),
    "camera inside a sphere": Case(scene(
        "SPHERE CENTER 0 0 0 RAD 3 m\nSPHERE CENTER 0 -0.5 2 RAD 0.5 blue",
        center="0.3 0.2 -0.5", light="LIGHT CENTER 0 1 0 RAD 0.1 COLOR 1 1 1"), "compare", "matches"),
    "camera inside a box": Case(scene(
        "BOX MIN -2 -2 -2 MAX 2 2 2 m\nSPHERE CENTER 0 -1 1 RAD 0.5 blue",
        center="0.3 0.2 -0.5", light="LIGHT CENTER 0 1.5 0 RAD 0.1 COLOR 1 1 1"), "compare", "matches"),
    "camera inside a light's RAD sphere that encloses a sphere": Case(scene(
        "SPHERE CENTER 0 0 0 RAD 0.1 m", center="0 0 -0.05",
        light="LIGHT CENTER 0.03 0.02 -0.06 RAD 0.2 COLOR 1 1 1", res=(32, 32)),
        "compare", "a diamond of light colour over the sphere"),
    # --- degenerate and extreme input: must render
    "RAYDEPTH 0": Case(scene(TREE, raydepth=0), "render", "as RAYDEPTH 1, as Tachyon"),
    "RAYDEPTH 1": Case(scene(TREE, raydepth=1), "render", "primary shading only, as Tachyon"),
    "RAYDEPTH 50": Case(scene(TREE, raydepth=50), "render", "as Tachyon"),
    "OPACITY 1.5 and -0.5": Case(scene(
        f"{FLOOR}\nSPHERE CENTER -0.8 0 0 RAD 0.7 {tex(op=1.5)}\nSPHERE CENTER 0.8 0 0 RAD 0.7 {tex(op=-0.5)}\n"
        f"SPHERE CENTER 0 0.3 2 RAD 0.9 blue"), "render", "used as given, as Tachyon"),
    "Ka+Kd+Ks > 1": Case(scene(
        f"{FLOOR}\nSPHERE CENTER -0.8 0 0 RAD 0.7 {tex(ka=0.8, kd=0.9, ks=0.7)}\n"
        f"SPHERE CENTER 0.8 0 0 RAD 0.7 {tex(ka=1.5, kd=1.5, ks=0.0)}"), "render", "used as given, as Tachyon"),
    "zero-area and repeated-vertex triangles": Case(scene(
        f"{FLOOR}\nTRI V0 0 0 0 V1 1 1 0 V2 2 2 0 m\nTRI V0 -1 0 0 V1 -1 0 0 V2 0 1 0 m\n"
        f"TRI V0 0.5 0.5 0 V1 0.5 0.5 0 V2 0.5 0.5 0 m\n"
        f"STRI V0 -1 -1 0 V1 -1 -1 0 V2 1 -1 0 N0 0 0 -1 N1 0 0 -1 N2 0 0 -1 m\n"
        f"SPHERE CENTER 0 0 1 RAD 0.5 blue"), "render", "not drawn, as Tachyon"),
    "STRI with zero vertex normals": Case(scene(
        "STRI V0 -1.5 -0.8 0 V1 0 -0.8 0 V2 -0.75 0.8 0 N0 0 0 0 N1 0 0 0 N2 0 0 0 m"), "render",
        "shaded with the face normal (as a TRI); Tachyon: ambient only (NaN normal)"),
    "STRI with opposite vertex normals": Case(scene(
        "STRI V0 0 -0.8 0 V1 1.5 -0.8 0 V2 0.75 0.8 0 N0 0 0 -1 N1 0 0 1 N2 0 0 -1 m"), "render",
        "as Tachyon"),
    "PLANE and RING with zero normal": Case(scene(
        "PLANE CENTER 0 -1 0 NORMAL 0 0 0 blue\nRING CENTER 0 1.2 0.5 NORMAL 0 0 0 INNER 0.1 OUTER 0.4 m"),
        "render", "not drawn, as Tachyon"),
    "zero radius SPHERE and RING": Case(scene(
        f"{FLOOR}\nSPHERE CENTER 0 0 0 RAD 0 m\nRING CENTER 0 0.5 0 NORMAL 0 0 -1 INNER 0 OUTER 0 m"),
        "render", "not drawn, as Tachyon"),
    "zero radius FCYLINDER and CYLINDER": Case(scene(
        f"{FLOOR}\nFCYLINDER BASE -1 0 0 APEX 1 0 0 RAD 0 m\nCYLINDER CENTER 0 0 1 AXIS 0 1 0 RAD 0 m"),
        "render", "not drawn; Tachyon draws an ambient-coloured line where a pixel's ray meets the axis exactly"),
    "zero-length FCYLINDER (BASE = APEX)": Case(scene(f"{FLOOR}\nFCYLINDER BASE 0 0 0 APEX 0 0 0 RAD 0.5 m"),
                                                "render", "not drawn, with a warning; as Tachyon"),
    "rays parallel to an infinite CYLINDER's axis": Case(scene(
        "CYLINDER CENTER 0 0 0 AXIS 0 0 1 RAD 0.5 m\nCYLINDER CENTER 1.2 0.3 0 AXIS 0 0 1 RAD 0.3 blue\n"
        "PLANE CENTER 0 0 10 NORMAL 0 0 -1 m"), "render", "as Tachyon"),
    "UPDIR parallel to VIEWDIR": Case(scene(TREE, viewdir="0 0 1", updir="0 0 2"), "render",
                                      "warning; a perpendicular up is used. Tachyon: one flat colour"),
    "UPDIR zero": Case(scene(TREE, updir="0 0 0"), "render",
                       "warning; a perpendicular up is used. Tachyon: one flat colour"),
    "ANTIALIASING 1000, 4x4, --max-memory 2M": Case(scene(TREE, res=(4, 4), aa=1000), "render",
                                                    "1001 spp in 5 passes", opts={"max_memory": 2 << 20}),
    "RESOLUTION 1536 1536 within --max-memory 2G": Case(scene(
        f"{FLOOR}\nSPHERE CENTER 0.3 0.2 2 RAD 0.9 blue", res=(1536, 1536)), "render", "as Tachyon",
        opts={"max_memory": 2 << 30}),
    "RESOLUTION 4096 2": Case(scene(TREE, res=(4096, 2)), "render", "as Tachyon"),
    "RESOLUTION 2 4096": Case(scene(TREE, res=(2, 4096)), "render", "as Tachyon"),
    # --- clear errors with the location
    "RESOLUTION 20000 20000 over --max-memory 1G": Case(scene(TREE, res=(20000, 20000)), "error",
                                                        "refused before allocating", opts={"max_memory": 1 << 30}),
    "SCALARVOL DIM 2000^3 over --max-memory 1G": Case(scene(
        "SCALARVOL MIN -1 -1 -1 MAX 1 1 1 DIM 2000 2000 2000 FILE none.vol m"), "error",
        "refused before reading the file", opts={"max_memory": 1 << 30}),
    "ZOOM 0": Case(scene(TREE, zoom="0"), "error", "error at the number"),
    "ASPECTRATIO 0": Case(scene(TREE).replace("ASPECTRATIO 1.0", "ASPECTRATIO 0"), "error", "error at the number"),
    "VIEWDIR 0 0 0": Case(scene(TREE, viewdir="0 0 0"), "error", "error at the vector"),
    "RESOLUTION 0 0": Case(scene(TREE, res=(0, 0)), "error", "error at the number"),
    "RESOLUTION -5 10": Case(scene(TREE, res=(-5, 10)), "error", "error at the number"),
    "CYLINDER AXIS 0 0 0": Case(scene(f"{FLOOR}\nCYLINDER CENTER 0 0 0 AXIS 0 0 0 RAD 0.5 m"), "error",
                                "error at the statement"),
    "nan in a position": Case(scene(f"{FLOOR}\nSPHERE CENTER nan 0 0 RAD 0.5 m"), "error", "error at the number"),
    "inf radius": Case(scene(f"{FLOOR}\nSPHERE CENTER 0 0 0 RAD inf m"), "error", "error at the number"),
    "1e39 (over the float32 range)": Case(scene(f"{FLOOR}\nSPHERE CENTER 1e39 0 0 RAD 0.5 m"), "error",
                                          "error at the number"),
}

_LOCATED = re.compile(r"^<stability>:\d+:\d+: error: ", re.MULTILINE)


def run_case(name: str) -> dict:
    """Run one case: ``outcome`` is ``rendered`` / ``refused`` (with ``error``), plus the
    comparison with Tachyon where both rendered, ``finite`` and our stats/warnings."""
    c = CASES[name]
    row = compare_text(c.text, c.res, **c.opts)
    row["case"] = name
    row["kind"] = c.kind
    row["what"] = c.what
    img = row.pop("image", None)
    row["finite"] = None if img is None else bool(np.isfinite(img).all())
    row["outcome"] = "refused" if row.get("ours_error") else "rendered"
    row["located"] = bool(row.get("ours_error") and _LOCATED.search(row["ours_error"]))
    return row


def case_line(row: dict) -> str:
    if row["outcome"] == "refused":
        first = row["ours_error"].splitlines()[0]
        return f"| {row['case']} | refused: `{first}` | located: {row['located']} |"
    m = (f"within {100 * row['within']:.2f}%, mae {row['mae']:.3f}, fg within {100 * row['fg_within']:.2f}%, "
         f"fg mae {row['fg_mae']:.3f}, max {row['max_err']}" if "within" in row else
         "Tachyon rendered nothing")
    extra = []
    if row["stats"].get("passes", 1) > 1:
        extra.append(f"{row['stats']['passes']} passes")
    if row["stats"].get("nonfinite_pixels"):
        extra.append(f"{row['stats']['nonfinite_pixels']} NaN/inf pixels")
    if row["warnings"]:
        extra.append(f"warning: {row['warnings'][0].split(': warning: ')[-1]}")
    return f"| {row['case']} | {row['what']} | {m}{'; ' if extra else ''}{'; '.join(extra)} |"


def _fmt(row: dict) -> str:
    if row.get("ours_error") or row.get("ref_error"):
        return f"ours: {row.get('ours_error')}; tachyon: {row.get('ref_error')}"
    s = (f"within {100 * row['within']:.2f}%  mae {row['mae']:.3f}  fg within {100 * row['fg_within']:.2f}%  "
         f"fg mae {row['fg_mae']:.3f}  within4 {100 * row['within4']:.2f}%  max {row['max_err']}  "
         f"fg px {row['fg_ref']}/{row['fg_ours']}")
    if row["stats"].get("nonfinite_pixels"):
        s += f"  NONFINITE {row['stats']['nonfinite_pixels']}"
    return s


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tachyon2mi.bench.stability",
                                description="Measure where the renderer breaks (see the module doc).")
    p.add_argument("--res", type=int, nargs=2, default=PRECISION_RES)
    p.add_argument("--scenes", nargs="*", default=PRECISION_SCENES)
    p.add_argument("--offsets", type=float, nargs="*", default=[0.0] + OFFSETS)
    p.add_argument("--no-cases", action="store_true", help="only the far-from-origin table")
    p.add_argument("--write-docs", metavar="PAGE", help="write the tables into PAGE's generated section")
    argv = list(sys.argv[1:] if argv is None else argv)
    a = p.parse_args(argv)
    if tachyon_exe() is None:
        print("tachyon-nox not found: nothing to compare with", file=sys.stderr)
        return 2
    lines = []

    def out(line: str = "") -> None:
        print(line, flush=True)
        lines.append(line)

    out("| case | within % | mae /255 | fg within % | fg mae /255 | within 4/255 % | max err | ours s |")
    out("|---|---|---|---|---|---|---|---|")
    for name in a.scenes:
        for d in a.offsets:
            r = precision_row(name, d, tuple(a.res))
            if "within" not in r:
                out(f"| {r['case']} | {_fmt(r)} |||||||")
                continue
            out(f"| {r['case']} | {100 * r['within']:.2f} | {r['mae']:.3f} | {100 * r['fg_within']:.2f} | "
                f"{r['fg_mae']:.3f} | {100 * r['within4']:.2f} | {r['max_err']} | {r['ours_s']:.1f} |")
    if not a.no_cases:
        out()
        out("| case | what happens | measured (vs tachyon-nox) |")
        out("|---|---|---|")
        for name in CASES:
            out(case_line(run_case(name)))
    if a.write_docs:
        from .. import docs_tables
        command = "python -m tachyon2mi.bench.stability " + " ".join(argv)
        docs_tables.write_section(a.write_docs, DOCS_SECTION, docs_tables.header(
            command, f"{'x'.join(map(str, a.res))} for the far-from-origin rows.") + "\n".join(lines))
        print(f"wrote the tables into {a.write_docs}")
    return 0


DOCS_SECTION = "python -m tachyon2mi.bench.stability"


if __name__ == "__main__":
    sys.exit(main())
