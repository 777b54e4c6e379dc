"""Refuse what cannot fit in memory *before* allocating it, and split samples into passes.

A scene file is a few bytes that can ask for terabytes: ``RESOLUTION 100000 100000``,
``DIM 4000 4000 4000``, ``NUMVERTS 2000000000``, ``SCAPE RES 100000 100000``, or
``-aasamples 100000`` on a big image.  Allocating first and failing later means swapping,
the OOM killer, or a Dr.Jit abort.  This module estimates the bytes each such request
needs (numpy model arrays + what the renderer builds from them, with generous constants),
compares them with a budget and raises :class:`~tachyon2mi.errors.SceneError` with the
location of the offending statement.

The budget: ``--max-memory`` (``RenderOptions.max_memory``, or :func:`cap`), else
``$TACHYON2MI_MAX_MEMORY``, else :data:`AVAILABLE_SHARE` of ``MemAvailable`` from
``/proc/meminfo`` (or of physical memory where there is no /proc).

For the parser: call :func:`check_allocation` (``nbytes, what, loc``) before making an
array from a count read in the file.  For the renderer: :func:`check_scene` before
compiling and :func:`passes` to split the sample count so that no pass holds more than
the budget's worth of per-sample state.
"""
from __future__ import annotations

import contextlib
import contextvars
import os
import re
from dataclasses import dataclass
from typing import Iterator, List, Optional

from .errors import SceneError

# Bytes per unit.  Model arrays are float64 (model.py); the renderer keeps float32 copies
# plus acceleration structures.  The constants are deliberately high: a refusal that is
# a little early is far better than a swap storm.
BYTES = {
    "pixel": 96,            # film (RGBA + weight, float32), develop, numpy float64 output, alpha
    "sample": 320,          # per-sample wavefront state of one pass (rays, throughput, RNG, hit)
    "voxel": 1 + 4 + 4,     # raw byte + float32 grid + one device copy
    "vertex": 72 + 48,      # VERTEXARRAY coords/normals/colors float64 + float32 mesh copies
    "triangle": 216 + 200,  # model (N,3,3)x3 float64 + mesh faces, normals, colours, BVH
    "sphere": 52 + 180,     # model arrays + ellipsoid data + BVH
    "cylinder": 76 + 260,   # model arrays + tube/cylinder data + BVH
    "primitive": 300,       # planes, rings, boxes (few; meshes of a handful of triangles)
    "image_texel": 3 + 16,  # IMAGEDEF uint8 RGB + float32 RGBA texture
    "scape_point": 8 + 48 + 24 + 36,   # height field + float64 verts/normals + float32 mesh
}
AVAILABLE_SHARE = 0.8
ENV_MAX = "TACHYON2MI_MAX_MEMORY"
_UNITS = {"": 1, "b": 1, "k": 1 << 10, "m": 1 << 20, "g": 1 << 30, "t": 1 << 40}

_cap: contextvars.ContextVar = contextvars.ContextVar("tachyon2mi_memory_cap", default=None)


def return_freed_memory_promptly() -> bool:
    """Make glibc hand large freed blocks back to the system at once (``mallopt``: every
    block over 1 MiB is its own mapping, the heap is trimmed past 8 MiB free). By default
    glibc raises its mapping threshold after the first large free, and the parser's and
    the compiler's temporaries (tens of MB each for a million spheres) then stay resident:
    10⁶ spheres peaked at 1.50 GB instead of 1.39 GB. Called by the command line only (a
    library user's process keeps its allocator settings). False where there is no glibc."""
    import ctypes
    try:
        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_mmap_threshold = -1, -3          # glibc's <malloc.h> values
        return bool(libc.mallopt(m_mmap_threshold, 1 << 20)) and bool(libc.mallopt(m_trim_threshold, 8 << 20))
    except (OSError, AttributeError):
        return False


def parse_size(text: str) -> int:
    """``"4G"``, ``"512M"``, ``"1.5g"``, ``"4GiB"``, ``"1000000"`` -> bytes (binary units)."""
    m = re.fullmatch(r"\s*(\d+(?:\.\d*)?|\.\d+)\s*([kKmMgGtT]?)(?:i?[bB])?\s*", str(text))
    if not m:
        raise ValueError(f"not a size: {text!r} (use e.g. 4G, 512M, 1000000)")
    n = int(float(m.group(1)) * _UNITS[m.group(2).lower()])
    if n <= 0:
        raise ValueError(f"size must be positive: {text!r}")
    return n


def format_size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} PiB"


def available_memory() -> Optional[int]:
    """``MemAvailable`` in bytes (Linux), else physical memory, else None."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def budget(max_memory: Optional[int] = None) -> Optional[int]:
    """The byte budget: explicit value, else :func:`cap`, else the env var, else a share of
    available memory.  None only where nothing is known (then nothing is refused)."""
    if max_memory:
        return int(max_memory)
    if _cap.get():
        return _cap.get()
    env = os.environ.get(ENV_MAX, "").strip()
    if env:
        try:
            return parse_size(env)
        except ValueError:
            pass          # a bad env value must not break parsing; the CLI validates its flag
    avail = available_memory()
    return int(avail * AVAILABLE_SHARE) if avail else None


def _budget_source(max_memory: Optional[int]) -> str:
    if max_memory or _cap.get():
        return "--max-memory"
    if os.environ.get(ENV_MAX, "").strip():
        return f"${ENV_MAX}"
    return f"{int(AVAILABLE_SHARE * 100)}% of available memory"


@contextlib.contextmanager
def cap(max_memory: Optional[int]) -> Iterator[None]:
    """Within the block, :func:`check_allocation` uses ``max_memory`` as the budget."""
    token = _cap.set(max_memory)
    try:
        yield
    finally:
        _cap.reset(token)


def check_allocation(nbytes: int, what: str, loc=None, max_memory: Optional[int] = None) -> None:
    """Raise :class:`SceneError` at ``loc`` if ``nbytes`` for ``what`` exceeds the budget.

    ``what`` names the request as the file wrote it, e.g. ``"NUMVERTS 2000000000"``.
    """
    limit = budget(max_memory)
    if limit is None or nbytes <= limit:
        return
    raise SceneError(f"{what} needs about {format_size(nbytes)}, more than the "
                     f"{format_size(limit)} allowed ({_budget_source(max_memory)})",
                     loc, hint="use a smaller value, or raise the limit with --max-memory")


# --------------------------------------------------------------------------- scene estimate


@dataclass(frozen=True)
class Item:
    """One memory request of a scene: what (as written), bytes, and where."""
    what: str
    nbytes: int
    loc: object = None


def estimate(scene, spp_per_pass: int = 1, resolution=None) -> List[Item]:
    """The big memory requests of ``scene`` rendered at ``resolution`` (default: the
    scene's) with ``spp_per_pass`` samples held at once, largest first."""
    w, h = resolution or scene.resolution
    g = scene.geometry
    items = [Item(f"RESOLUTION {w} {h}", w * h * BYTES["pixel"], scene.loc),
             Item(f"RESOLUTION {w} {h} at {max(spp_per_pass, 1)} sample(s) per pixel and pass",
                  w * h * max(spp_per_pass, 1) * BYTES["sample"], scene.loc)]
    for v in g.volumes:
        x, y, z = v.dim
        items.append(Item(f"SCALARVOL DIM {x} {y} {z}", x * y * z * BYTES["voxel"], v.loc))
    for s in g.scapes:
        m, n = s.res
        items.append(Item(f"SCAPE RES {m} {n}", m * n * BYTES["scape_point"], s.loc))
    for im in scene.images:
        x, y, z = im.resolution
        items.append(Item(f"IMAGEDEF {im.name} RESOLUTION {x} {y} {z}",
                          x * y * z * BYTES["image_texel"], im.loc))
    for label, n, unit in (("triangles", len(g.triangles), "triangle"),
                           ("spheres", len(g.spheres), "sphere"),
                           ("cylinders", len(g.cylinders) + len(g.infinite_cylinders), "cylinder"),
                           ("planes, rings, boxes", len(g.planes) + len(g.rings) + len(g.boxes),
                            "primitive")):
        if n:
            items.append(Item(f"{n} {label}", n * BYTES[unit]))
    return sorted(items, key=lambda i: i.nbytes, reverse=True)


def check_scene(scene, options=None, resolution=None) -> List[Item]:
    """Refuse (SceneError at the statement) what cannot fit; return the estimate.

    One pass of one sample per pixel must fit along with the scene: more samples are
    split into passes by :func:`passes`, so the sample count alone never refuses.
    """
    max_memory = getattr(options, "max_memory", None)
    limit = budget(max_memory)
    items = estimate(scene, 1, resolution)
    if limit is None:
        return items
    for it in items:
        check_allocation(it.nbytes, it.what, it.loc, max_memory)
    total = sum(i.nbytes for i in items)
    if total > limit:
        top = ", ".join(f"{i.what} ({format_size(i.nbytes)})" for i in items[:3])
        raise SceneError(f"the scene needs about {format_size(total)} in all, more than the "
                         f"{format_size(limit)} allowed ({_budget_source(max_memory)}); "
                         f"largest: {top}", scene.loc,
                         hint="lower -res, or raise the limit with --max-memory")
    return items


def passes(width: int, height: int, spp: int, budget_bytes: Optional[int]) -> List[int]:
    """Samples per pixel of each pass: as few passes as the budget allows, sizes within 1
    of each other, summing to ``spp``.  ``budget_bytes`` is what the sample state may use
    (None: all in one pass).  Raises SceneError if not even 1 sample per pixel fits."""
    if spp < 1:
        raise ValueError(f"spp must be >= 1, got {spp}")
    if width < 1 or height < 1:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    if budget_bytes is None:
        return [spp]
    per_spp = width * height * BYTES["sample"]
    most = budget_bytes // per_spp
    if most < 1:
        raise SceneError(f"one sample per pixel at {width}x{height} needs about "
                         f"{format_size(per_spp)}, more than the {format_size(budget_bytes)} "
                         f"available for rendering", hint="lower -res, or raise --max-memory")
    n = -(-spp // most)                          # ceil: number of passes
    base, extra = divmod(spp, n)
    return [base + 1] * extra + [base] * (n - extra)
