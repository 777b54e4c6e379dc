"""``python -m tachyon2mi.conformance``: our renders against the real Tachyon, pixel by pixel.

For each scene both renderers write an 8-bit PPM; with e = max over R, G, B of
|ours − Tachyon| per pixel the tool reports

* ``within``: share of pixels with e ≤ 2;  ``mae``: mean |Δ| over pixels and channels,
  in 1/255 units;  ``max_err``: the largest e;
* the same two over the *foreground* (pixels where either image differs from the
  scene's BACKGROUND, quantised as Tachyon quantises it) and both foreground counts;
* both wall times, their ratio, and our own ``render_s`` (from ``--stats``);
* for antialiased scenes, Tachyon's noise floor: ``-numthreads 1`` against
  ``-numthreads 2`` (different jitter streams, spec §12).

Bounds (:func:`bounds_ok`; the exit status is 1 when a scene misses them):
without antialiasing, ``within`` ≥ 99 % and ``mae`` ≤ 0.5/255 over the whole image
and over the foreground, and foreground counts within 1 % (or 2 pixels) of Tachyon's;
with antialiasing, ``mae`` ≤ 1.25 × the floor's mae + 0.5/255, whole and foreground.

``--all`` checks every Tachyon example scene and every file of the project's corpus
(:func:`all_scenes`); ``--write-docs PAGE`` writes the table into that page's generated
section (:mod:`tachyon2mi.docs_tables`): ``python -m tachyon2mi.conformance --all
--write-docs docs/accuracy.md`` regenerates docs/accuracy.md's table.

Renderer failures are results, not tracebacks: Tachyon exits 0 after a parse error
(spec §11), so its messages and the missing output file are what count.  A scene
Tachyon itself cannot render is reported as ``reference-error`` and does not fail
the run.  Scenes with the legacy header ``BEGIN_SCENE OUTFILE f RESOLUTION x y
VERBOSE n`` (Intel TBB copies) are given to Tachyon as a cleaned temporary copy that
sees the scene folder's data through symlinks (the folder may be read-only); we
render the original.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from typing import List, Optional, Sequence, Tuple

import numpy as np

from . import imageio

__all__ = ["compare", "bounds_ok", "check_scene", "main", "Bounds", "all_scenes"]

EXAMPLES = "/usr/share/doc/tachyon/examples/scenes"          # Debian's tachyon-doc
CORPUS = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
                      "shared", "corpus")                       # ../shared/corpus of the checkout


def all_scenes(examples: str = EXAMPLES, corpus: str = CORPUS) -> List[str]:
    """Every Tachyon example scene, then every corpus file, each folder sorted by name
    (a folder that is absent adds nothing)."""
    out = []
    for folder in (examples, corpus):
        if os.path.isdir(folder):
            out += sorted(os.path.join(folder, n) for n in os.listdir(folder) if n.endswith(".dat"))
    return out


# --------------------------------------------------------------------------- metrics


def compare(ref_u8: np.ndarray, ours_u8: np.ndarray, background_u8=None) -> dict:
    """Pixel statistics of ``ours_u8`` against ``ref_u8`` (both (H, W, 3) uint8).

    ``background_u8``: the background colour (3 ints); None means every pixel is
    foreground.  ``mae`` values are in 1/255 units (LSBs).
    """
    ref = np.asarray(ref_u8)
    ours = np.asarray(ours_u8)
    if ref.shape != ours.shape or ref.ndim != 3 or ref.shape[2] != 3:
        raise ValueError(f"image sizes differ: reference {ref.shape}, ours {ours.shape}")
    diff = np.abs(ours.astype(np.int16) - ref.astype(np.int16))
    e = diff.max(axis=2)
    if background_u8 is None:
        fg_ref = fg_ours = np.ones(e.shape, bool)
    else:
        bg = np.asarray(background_u8, dtype=np.int16).reshape(1, 1, 3)
        fg_ref = (ref != bg).any(axis=2)
        fg_ours = (ours != bg).any(axis=2)
    fg = fg_ref | fg_ours
    n_fg = int(fg.sum())
    return {
        "pixels": int(e.size),
        "within": float(np.mean(e <= 2)),
        "mae": float(diff.mean()),
        "max_err": int(e.max()),
        "fg_pixels": n_fg,
        "fg_within": float(np.mean(e[fg] <= 2)) if n_fg else 1.0,
        "fg_mae": float(diff[fg].mean()) if n_fg else 0.0,
        "fg_ref": int(fg_ref.sum()),
        "fg_ours": int(fg_ours.sum()),
    }


@dataclass(frozen=True)
class Bounds:
    """The acceptance bounds; mae values in 1/255 units."""
    within: float = 0.99
    mae: float = 0.5
    fg_count_rel: float = 0.01
    fg_count_abs: int = 2
    floor_factor: float = 1.25


def bounds_ok(metrics: dict, antialiased: bool, floor=None, bounds: Bounds = Bounds()) -> Tuple[bool, List[str]]:
    """Whether ``metrics`` (from :func:`compare`) meet the bounds; the reasons when not.

    ``floor``: Tachyon's noise floor for an antialiased scene, either a number (its mae,
    used for the whole image and the foreground) or a :func:`compare` dict (``mae`` and
    ``fg_mae``).  None counts as 0, which makes the antialiased bound strict.
    """
    reasons = []
    if antialiased:
        if isinstance(floor, dict):
            f_all, f_fg = floor["mae"], floor["fg_mae"]
        else:
            f_all = f_fg = float(floor or 0.0)
        for key, f in (("mae", f_all), ("fg_mae", f_fg)):
            limit = bounds.floor_factor * f + bounds.mae
            if not metrics[key] <= limit:
                reasons.append(f"{key} {metrics[key]:.3f}/255 > {limit:.3f}/255 "
                               f"(= {bounds.floor_factor} x floor {f:.3f} + {bounds.mae})")
        return not reasons, reasons
    for key in ("within", "fg_within"):
        if not metrics[key] >= bounds.within:
            reasons.append(f"{key} {100 * metrics[key]:.2f}% < {100 * bounds.within:.0f}%")
    for key in ("mae", "fg_mae"):
        if not metrics[key] <= bounds.mae:
            reasons.append(f"{key} {metrics[key]:.3f}/255 > {bounds.mae}/255")
    ref_n, our_n = metrics["fg_ref"], metrics["fg_ours"]
    slack = max(bounds.fg_count_rel * ref_n, bounds.fg_count_abs)
    if abs(our_n - ref_n) > slack:
        reasons.append(f"foreground {our_n} px vs Tachyon's {ref_n} (allowed ±{slack:g})")
    return not reasons, reasons


# --------------------------------------------------------------------------- scene facts

_LEGACY = re.compile(
    r"\A(?P<pre>(?:\s*#[^\n]*\n)*\s*BEGIN_SCENE\s+)"
    r"(?:OUTFILE\s+\S+\s+)?(?P<res>RESOLUTION\s+\S+\s+\S+)(?P<verbose>\s+VERBOSE\s+\S+)?",
    re.IGNORECASE)
_AA = re.compile(r"\bANTIALIASING\s+(-?\d+)", re.IGNORECASE)
_BG = re.compile(r"(?:^|\s)BACKGROUND\s+(\S+)\s+(\S+)\s+(\S+)", re.IGNORECASE)


def legacy_fixed(text: str) -> Optional[str]:
    """The scene text without the legacy OUTFILE/VERBOSE header words, or None if modern."""
    m = _LEGACY.match(text)
    if not m or not re.search(r"OUTFILE|VERBOSE", m.group(0), re.IGNORECASE):
        return None
    return m.group("pre") + m.group("res") + text[m.end():]


@dataclass
class SceneFacts:
    """What the comparison needs to know about a scene."""
    background_u8: Optional[Tuple[int, int, int]]
    antialiasing: int
    source: str                       # "parser" | "text" | "corner"


def scene_facts(path: str, text: str) -> SceneFacts:
    """Background colour (quantised as Tachyon does, spec §10) and antialiasing.

    Our parser is asked first; if it is not importable or rejects the scene, a plain
    text search stands in, and the caller falls back to the corner pixel for the colour.
    """
    try:
        from .errors import WarningSink
        from .parser import parse
        sc = parse(path, warn=WarningSink())
        bg = None if sc.settings.gradient is not None else sc.settings.background
        q = None if bg is None else tuple(int(x) for x in imageio.quantize(np.array(bg)))
        return SceneFacts(q, int(sc.camera.antialiasing), "parser")
    except Exception:            # any parser failure: the text search below is good enough
        pass
    aa = _AA.search(text)
    bg = _BG.search(text)
    q = None
    if bg:
        try:
            q = tuple(int(x) for x in imageio.quantize(np.array([float(v) for v in bg.groups()])))
        except ValueError:
            q = None
    return SceneFacts(q, int(aa.group(1)) if aa else 0, "text" if q else "corner")


def _aasamples(args: Sequence[str]) -> Optional[int]:
    """The value of the last ``-aasamples n`` in a Tachyon-style argument list."""
    val = None
    for i, a in enumerate(args[:-1]):
        if a == "-aasamples":
            try:
                val = int(args[i + 1])
            except ValueError:
                pass
    return val


# --------------------------------------------------------------------------- running


@dataclass
class Run:
    """One renderer run."""
    image: Optional[np.ndarray] = None
    wall_s: float = 0.0
    error: Optional[str] = None
    stats: dict = field(default_factory=dict)
    log: str = ""


_TACHYON_FAIL = re.compile(r"Parse Error|Parser failed|Aborting render", re.IGNORECASE)


def _tail(text: str, n: int = 6) -> str:
    lines = [l.strip() for l in text.replace("\r", "\n").splitlines() if l.strip()]
    return " | ".join(lines[-n:])


def _number(text: str):
    try:
        return int(text)
    except ValueError:
        try:
            return float(text)
        except ValueError:
            return text


def stats_objects(text: str) -> list:
    """Every ``--stats`` JSON object in ``text`` (one per line), in order."""
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line.startswith("{") and line.endswith("}"):
            try:
                obj = json.loads(line)
            except ValueError:
                continue
            if isinstance(obj, dict):
                out.append(obj)
    return out


def _stats_line(*streams: str) -> dict:
    """Our ``--stats``: the last JSON object line (stderr first), or else indented
    ``key: value`` lines under a ``<file>:`` line; {} when there is none."""
    for text in streams:
        objs = stats_objects(text)
        if objs:
            return objs[-1]
    stats = {}
    for text in streams:
        for m in re.finditer(r"^[ \t]+([A-Za-z_][\w.]*): (\S.*)$", text, re.MULTILINE):
            stats[m.group(1)] = _number(m.group(2).strip())
    return stats


def _package_env() -> dict:
    """The environment with this package importable from any cwd (it may not be installed)."""
    env = dict(os.environ)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = os.pathsep.join([root] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    return env


def run_renderer(cmd: List[str], cwd: str, out: str, timeout: float, tachyon: bool,
                 env: Optional[dict] = None) -> Run:
    """Run one render; read its PPM.  Never raises for a renderer's failure."""
    if os.path.exists(out):
        os.unlink(out)
    t0 = time.perf_counter()
    try:
        p = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, errors="replace",
                           timeout=timeout)
    except FileNotFoundError:
        return Run(error=f"command not found: {cmd[0]}")
    except subprocess.TimeoutExpired:
        return Run(wall_s=time.perf_counter() - t0, error=f"timed out after {timeout:g} s")
    wall = time.perf_counter() - t0
    log = p.stdout + p.stderr
    run = Run(wall_s=wall, stats=_stats_line(p.stderr, p.stdout), log=log)
    if p.returncode != 0:
        run.error = f"exit status {p.returncode}: {_tail(p.stderr or p.stdout)}"
    elif tachyon and _TACHYON_FAIL.search(p.stdout) and not os.path.exists(out):
        run.error = f"Tachyon failed: {_tail(p.stdout)}"
    elif not os.path.exists(out):
        run.error = f"no image written: {_tail(log)}"
    else:
        try:
            img = imageio.read_image_any(out)
            if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] < 3:
                raise ValueError(f"expected an 8-bit RGB image, got {img.dtype} {img.shape}")
            run.image = np.ascontiguousarray(img[..., :3])
        except (OSError, ValueError) as e:
            run.error = f"unreadable image: {e}"
    return run


def _tachyon_default_threads(args: Sequence[str]) -> Optional[int]:
    """Threads Tachyon uses with ``args``; None when unknown."""
    if "-numthreads" in args:
        return None
    try:
        return int(os.environ.get("RTFORCECPUCOUNT") or 0) or os.cpu_count()
    except ValueError:
        return None


def _link_folder(src_dir: str, dst_dir: str, skip: str) -> None:
    """Make ``dst_dir`` see every entry of ``src_dir`` (so relative data paths resolve)."""
    for name in os.listdir(src_dir):
        if name != skip and not os.path.exists(os.path.join(dst_dir, name)):
            os.symlink(os.path.join(src_dir, name), os.path.join(dst_dir, name))


def reference_input(path: str, text: str, work: str) -> Tuple[str, str]:
    """(scene argument, cwd) for Tachyon: the scene in its folder, or a cleaned copy."""
    folder = os.path.dirname(os.path.abspath(path))
    fixed = legacy_fixed(text)
    if fixed is None:
        return os.path.abspath(path), folder
    copy_dir = os.path.join(work, "legacy")
    os.makedirs(copy_dir, exist_ok=True)
    name = os.path.basename(path)
    with open(os.path.join(copy_dir, name), "w") as fh:
        fh.write(fixed)
    _link_folder(folder, copy_dir, skip=name)
    return os.path.join(copy_dir, name), copy_dir


# --------------------------------------------------------------------------- one scene


@dataclass
class Options:
    tachyon: str = "tachyon-nox"
    out: str = "conformance-out"
    res: Optional[Tuple[int, int]] = None
    args: List[str] = field(default_factory=list)          # for both renderers
    ours_args: List[str] = field(default_factory=list)
    ours_cmd: Optional[List[str]] = None                   # None: python -m tachyon2mi ... --stats
    floor: bool = True
    timeout: float = 1800.0
    bounds: Bounds = Bounds()


def _strip(ref: np.ndarray, ours: np.ndarray) -> np.ndarray:
    """reference | ours | 8×|difference|, side by side."""
    diff = np.minimum(np.abs(ours.astype(np.int16) - ref.astype(np.int16)) * 8, 255).astype(np.uint8)
    return np.concatenate([ref, ours, diff], axis=1)


def _safe_name(path: str, taken: set) -> str:
    base = re.sub(r"[^A-Za-z0-9_.-]", "_", os.path.splitext(os.path.basename(path))[0]) or "scene"
    name, i = base, 2
    while name in taken:
        name, i = f"{base}_{i}", i + 1
    taken.add(name)
    return name


def check_scene(path: str, opt: Options, name: Optional[str] = None) -> dict:
    """Render ``path`` with both renderers and compare; returns one result row."""
    name = name or os.path.splitext(os.path.basename(path))[0]
    row = {"scene": name, "path": path, "status": "pass", "reasons": []}
    try:
        with open(path, errors="replace") as fh:
            text = fh.read()
    except OSError as e:
        row.update(status="reference-error", reasons=[f"cannot read scene: {e.strerror}"])
        return row
    facts = scene_facts(path, text)
    common = list(opt.args) + (["-res", str(opt.res[0]), str(opt.res[1])] if opt.res else [])
    aa = _aasamples(common + list(opt.ours_args))
    antialiased = (facts.antialiasing if aa is None else aa) > 0
    row["antialiased"] = antialiased

    with tempfile.TemporaryDirectory(prefix="t2mi-conf-") as work:
        scene_arg, ref_cwd = reference_input(path, text, work)
        row["legacy_copy"] = scene_arg != os.path.abspath(path)

        def tachyon(out_name, extra=()):
            out = os.path.join(work, out_name)
            cmd = [opt.tachyon, scene_arg, "-format", "PPM", "-o", out] + common + list(extra)
            return run_renderer(cmd, ref_cwd, out, opt.timeout, tachyon=True)

        ref = tachyon("ref.ppm")
        our_out = os.path.join(work, "ours.ppm")
        base_cmd = opt.ours_cmd or [sys.executable, "-m", "tachyon2mi"]
        stats_flag = [] if opt.ours_cmd else ["--stats"]
        ours_cmd = base_cmd + [os.path.abspath(path), "-o", our_out, "-format", "PPM"] + stats_flag \
            + common + list(opt.ours_args)
        ours = run_renderer(ours_cmd, os.path.dirname(os.path.abspath(path)), our_out, opt.timeout,
                            tachyon=False, env=None if opt.ours_cmd else _package_env())

        row["tachyon_s"] = round(ref.wall_s, 4)
        row["ours_s"] = round(ours.wall_s, 4)
        row["ratio"] = round(ours.wall_s / ref.wall_s, 3) if ref.wall_s > 0 and ours.image is not None else None
        row["render_s"] = ours.stats.get("render_s")
        row["stats"] = ours.stats
        notes = [l.strip() for l in ref.log.splitlines() if re.search(r"error|warning", l, re.IGNORECASE)]
        if notes:
            row["tachyon_messages"] = list(dict.fromkeys(notes))[:5]
        if ref.error:
            row.update(status="reference-error", reasons=[ref.error] + ([f"ours: {ours.error}"] if ours.error else []))
            return row
        if ours.error:
            row.update(status="error", reasons=[ours.error])
            return row
        bg = facts.background_u8
        if bg is None and facts.source == "corner":
            bg = tuple(int(v) for v in ref.image[0, 0])
        row["background"] = list(bg) if bg is not None else None     # None: a gradient
        row["background_from"] = facts.source
        try:
            metrics = compare(ref.image, ours.image, bg)
        except ValueError as e:
            row.update(status="error", reasons=[str(e)])
            return row
        row.update({k: (round(v, 6) if isinstance(v, float) else v) for k, v in metrics.items()})

        floor = None
        if antialiased and opt.floor:
            one = tachyon("t1.ppm", ["-numthreads", "1"])
            # The reference already ran with Tachyon's default thread count (CPUs, or
            # RTFORCECPUCOUNT; spec §1); where that is 2 it *is* the 2-thread render.
            two = ref if _tachyon_default_threads(common) == 2 else tachyon("t2.ppm", ["-numthreads", "2"])
            if one.image is not None and two.image is not None:
                floor = compare(one.image, two.image, bg)
                row["floor_mae"] = round(floor["mae"], 6)
                row["floor_fg_mae"] = round(floor["fg_mae"], 6)
            else:
                row["reasons"].append(f"noise floor not measured: {one.error or two.error}")
        ok, reasons = bounds_ok(metrics, antialiased, floor, opt.bounds)
        row["reasons"] += reasons
        row["status"] = "pass" if ok else "fail"
        os.makedirs(opt.out, exist_ok=True)
        strip_path = os.path.join(opt.out, f"{name}_cmp.png")
        imageio.write_image(strip_path, _strip(ref.image, ours.image), "PNG")
        row["cmp_png"] = strip_path
    return row


# --------------------------------------------------------------------------- reporting

_COLUMNS = (  # (header, key, format)
    ("scene", "scene", "{}"), ("status", "status", "{}"),
    ("within %", "within", "{:.2%}"), ("mae /255", "mae", "{:.3f}"),
    ("fg within %", "fg_within", "{:.2%}"), ("fg mae /255", "fg_mae", "{:.3f}"),
    ("fg px Tachyon", "fg_ref", "{}"), ("fg px ours", "fg_ours", "{}"),
    ("max err", "max_err", "{}"), ("floor mae", "floor_mae", "{:.3f}"),
    ("Tachyon s", "tachyon_s", "{:.2f}"), ("ours s", "ours_s", "{:.2f}"),
    ("ours/Tachyon", "ratio", "{:.1f}"), ("render_s", "render_s", "{:.3f}"),
)


def _cell(row: dict, key: str, fmt: str) -> str:
    v = row.get(key)
    if v is None:
        return "–"
    try:
        return fmt.format(v).replace("%", "") if fmt.endswith("%}") else fmt.format(v)
    except (ValueError, TypeError):
        return str(v)


def markdown_table(rows: List[dict]) -> str:
    """A GitHub-markdown table of the results (for the README)."""
    head = "| " + " | ".join(h for h, _, _ in _COLUMNS) + " |"
    rule = "|" + "|".join("---" for _ in _COLUMNS) + "|"
    body = ["| " + " | ".join(_cell(r, k, f) for _, k, f in _COLUMNS) + " |" for r in rows]
    return "\n".join([head, rule] + body) + "\n"


def summary_line(row: dict) -> str:
    """One printed line per scene: status, the figures, both times."""
    if "within" not in row:
        return f"{row['scene']}: {row['status'].upper()}: {'; '.join(row['reasons'])}"
    s = (f"{row['scene']}: {row['status'].upper()}  within {row['within']:.2%}  mae {row['mae']:.3f}  "
         f"fg within {row['fg_within']:.2%}  fg mae {row['fg_mae']:.3f}  "
         f"fg px {row['fg_ref']}/{row['fg_ours']}  max {row['max_err']}")
    if row.get("floor_mae") is not None:
        s += f"  floor {row['floor_mae']:.3f}/{row['floor_fg_mae']:.3f}"
    s += f"  Tachyon {row['tachyon_s']:.2f}s  ours {row['ours_s']:.2f}s"
    if row.get("ratio") is not None:
        s += f" (x{row['ratio']:.1f})"
    if row.get("render_s") is not None:
        s += f"  render_s {row['render_s']:.3f}"
    if row["reasons"]:
        s += "\n    " + "\n    ".join(row["reasons"])
    return s


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m tachyon2mi.conformance",
                                description="Compare tachyon2mi renders with Tachyon's, pixel by pixel.")
    p.add_argument("scenes", nargs="*", metavar="SCENE")
    p.add_argument("--all", action="store_true",
                   help="every Tachyon example scene and every corpus file (after any SCENEs)")
    p.add_argument("--corpus", default=CORPUS, metavar="DIR",
                   help="the corpus folder --all reads (default: ../shared/corpus of the checkout)")
    p.add_argument("--tachyon", default="tachyon-nox", help="the reference renderer (default: tachyon-nox)")
    p.add_argument("--out", default="conformance-out", help="folder for <scene>_cmp.png strips")
    p.add_argument("--res", nargs=2, type=int, metavar=("W", "H"), help="-res W H for both renderers")
    p.add_argument("--args", default="", help="Tachyon-style flags for both renderers, e.g. \"-aasamples 4\"")
    p.add_argument("--ours-args", default="", help="extra flags for our renderer only")
    p.add_argument("--ours-cmd", default=None,
                   help="replace 'python -m tachyon2mi' by this command (no --stats is added)")
    p.add_argument("--no-floor", action="store_true", help="skip the noise-floor renders of antialiased scenes")
    p.add_argument("--timeout", type=float, default=1800.0, help="seconds per render (default 1800)")
    p.add_argument("--json", metavar="FILE", help="write all figures as JSON")
    p.add_argument("--markdown", metavar="FILE", help="write all figures as a markdown table")
    p.add_argument("--write-docs", metavar="PAGE",
                   help="write the table into PAGE's generated section (e.g. docs/accuracy.md)")
    return p


DOCS_SECTION = "python -m tachyon2mi.conformance --all"


def write_docs(page: str, argv: Sequence[str], rows: List[dict], counts: dict) -> None:
    """The table into ``page``'s section :data:`DOCS_SECTION` (the command that regenerates it;
    the header names the exact command line that ran)."""
    from . import docs_tables
    summary = ", ".join(f"{n} {s}" for s, n in counts.items() if n)
    command = "python -m tachyon2mi.conformance " + " ".join(shlex.quote(a) for a in argv)
    text = (docs_tables.header(command, f"{len(rows)} scenes: {summary}.")
            + markdown_table(rows))
    docs_tables.write_section(page, DOCS_SECTION, text)
    print(f"wrote the table into {page}")


def main(argv: Optional[Sequence[str]] = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    a = _parser().parse_args(argv)
    if a.all:
        a.scenes = list(a.scenes) + all_scenes(corpus=a.corpus)
    if not a.scenes:
        _parser().error("no scene: give SCENE files or --all")
    if a.write_docs and not a.all:
        _parser().error("--write-docs writes the table of every scene: use it with --all")
    opt = Options(tachyon=a.tachyon, out=a.out, res=tuple(a.res) if a.res else None,
                  args=shlex.split(a.args), ours_args=shlex.split(a.ours_args),
                  ours_cmd=shlex.split(a.ours_cmd) if a.ours_cmd else None,
                  floor=not a.no_floor, timeout=a.timeout)
    if shutil.which(opt.tachyon) is None:
        print(f"conformance: the reference renderer {opt.tachyon!r} was not found (see --tachyon)",
              file=sys.stderr)
        return 2
    rows, taken, interrupted = [], set(), False
    try:
        for scene in a.scenes:
            row = check_scene(scene, opt, _safe_name(scene, taken))
            rows.append(row)
            print(summary_line(row), flush=True)
    except KeyboardInterrupt:          # keep what was measured: the tables below still get written
        interrupted = True
        print(f"interrupted after {len(rows)} of {len(a.scenes)} scenes", file=sys.stderr)
    counts = {s: sum(r["status"] == s for r in rows) for s in ("pass", "fail", "error", "reference-error")}
    print(", ".join(f"{n} {s}" for s, n in counts.items() if n))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(rows, fh, indent=1)
            fh.write("\n")
    if a.markdown:
        with open(a.markdown, "w") as fh:
            fh.write(markdown_table(rows))
    if a.write_docs and not interrupted:       # a partial table would drop scenes from the page
        write_docs(a.write_docs, argv, rows, counts)
    if interrupted:
        return 130
    return 1 if counts["fail"] or counts["error"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
