"""``tachyon2mi SCENE [SCENE...] [options]``: Tachyon's command line, rendered with Mitsuba.

Every option of Tachyon 0.99b6 (spec §1) is accepted with its single-dash spelling,
matched exactly and case-sensitively, before or after the scene names, so VMD's own
command ``tachyon -aasamples 12 scene.dat -format TARGA -o scene.tga`` works with
``tachyon2mi`` in place of ``tachyon``.  Our own options are GNU-style (``--spp 64``,
``--spp=64``).  The option table :data:`OPTIONS` drives parsing *and* ``--help``.

Exit status: 0 ok; 1 a scene (or environment) error, printed as ``file:line:col: error:``
without a traceback; 2 a usage error; 130 interrupted (Ctrl-C), leaving no partial file.

``--check`` parses and prints a summary; it imports neither Mitsuba nor Dr.Jit.  The
renderer (:mod:`tachyon2mi.render`) and image writer (:mod:`tachyon2mi.imageio`) are
imported only on the render path.
"""
from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Sequence, Tuple

from . import __version__, batch_flags
from .errors import RenderSink, SceneError, WarningSink, did_you_mean, from_ctrl_c
from .cli_values import _choice, _float, _int, _positive_float, _size, _text
from .options import RenderOptions
from .overrides import (FOG_FLAGS, HIGHLIGHT_FLAGS, NORMAL_FIXUPS, SHADER_FLAGS,
                        SHADOW_FILTER_FLAGS, TRANS_FLAGS, Overrides)

PROG = "tachyon2mi"
EXIT_OK, EXIT_SCENE, EXIT_USAGE, EXIT_INTERRUPT = 0, 1, 2, 130


class UsageError(Exception):
    """A bad command line: printed with a pointer to --help, exit status 2."""


# --------------------------------------------------------------------------- the option table


@dataclass(frozen=True)
class Opt:
    """One option: spellings, where its value goes, how many values, and its help line."""
    names: Tuple[str, ...]
    dest: str
    group: str
    help: str
    nargs: int = 0
    conv: Callable = _text
    const: object = True          # stored for nargs == 0
    metavar: str = ""
    append: bool = False          # collect every occurrence (the -trans_* flags)


G_SCENE = "Scene changes (Tachyon flags, applied after parsing; spec §1)"
G_OUTPUT = "Output"
G_RENDER = "Rendering"
G_INFO = "Information"
G_COMPAT = "Accepted for compatibility, no effect"

OPTIONS: Tuple[Opt, ...] = (
    # scene changes
    Opt(("-res",), "res", G_SCENE, "image size; changes the horizontal field of view as in Tachyon",
        2, _int(1), metavar="X Y"),
    Opt(("-aasamples",), "aasamples", G_SCENE, "ANTIALIASING n: n+1 samples per pixel", 1, _int(0),
        metavar="N"),
    Opt(("-raydepth",), "raydepth", G_SCENE, "maximum recursion depth (camera RAYDEPTH)", 1,
        _int(0), metavar="N"),
    *(Opt((flag,), "shader_mode", G_SCENE, f"shader mode {mode.upper()} (overrides SHADER_MODE)",
          const=mode) for flag, mode in SHADER_FLAGS.items()),
    Opt(("-rescale_lights",), "rescale_lights", G_SCENE,
        "direct-light scale, used only if F < 1", 1, _float, metavar="F"),
    Opt(("-auto_skylight",), "auto_skylight", G_SCENE,
        "ambient occlusion of colour F; light scale becomes max(0, 1-F)", 1, _float, metavar="F"),
    Opt(("-add_skylight",), "add_skylight", G_SCENE, "ambient occlusion of colour F, lights unchanged",
        1, _float, metavar="F"),
    Opt(("-skylight_samples",), "skylight_samples", G_SCENE,
        "AO samples for the two options above (default 128)", 1, _int(1), metavar="N"),
    *(Opt((flag,), "highlight", G_SCENE, f"{name} highlights (default blinn)", const=name)
      for flag, name in HIGHLIGHT_FLAGS.items()),
    *(Opt((flag,), "trans", G_SCENE,
          "transparency: orig resets, raster3d/vmd add a mode" if name == "orig"
          else f"add the {name} transparency mode", const=name, append=True)
      for flag, name in TRANS_FLAGS.items()),
    Opt(("-trans_max_surfaces",), "trans_max_surfaces", G_SCENE,
        "most transparent surfaces a ray shows", 1, _int(0), metavar="N"),
    *(Opt((flag,), "shadow_filter", G_SCENE,
          f"transparent objects {'do' if on else 'do not'} filter shadows", const=on)
      for flag, on in SHADOW_FILTER_FLAGS.items()),
    *(Opt((flag,), "fog_vmd", G_SCENE,
          "planar (VMD/OpenGL) fog" if vmd else
          "radial fog (the default; -fog_radial is the usage text's spelling)", const=vmd)
      for flag, vmd in FOG_FLAGS.items()),
    Opt(("-normalfixup",), "normal_fixup", G_SCENE, "STRI/VCSTRI normal rule (spec §7.3)", 1,
        _choice(*NORMAL_FIXUPS), metavar="off|flip|guess"),
    Opt(("-camfile",), "camfile", G_SCENE,
        "render one frame per line of FILE (9 numbers: viewdir updir center), "
        "written as NAME.0000.EXT, NAME.0001.EXT, ...", 1, metavar="FILE"),
    # output
    Opt(("-o", "--output"), "output", G_OUTPUT,
        "output file, or a folder (existing, or ending in /) for a batch; "
        "default: the scene name with .png in the current folder", 1, metavar="PATH"),
    Opt(("-format", "--format"), "format", G_OUTPUT,
        "TARGA, BMP, PPM, PPM48, PSD48, RGB, PNG, EXR or JPEG; default: from a known "
        "extension, else TARGA (as Tachyon)", 1, metavar="FMT"),
    Opt(("-clamp",), "post", G_OUTPUT, "clamp to 0..1 when writing (default)", const="clamp"),
    Opt(("-normalize",), "post", G_OUTPUT, "map the image's min..max to 0..1", const="normalize"),
    Opt(("-gamma",), "gamma", G_OUTPUT, "normalize, then raise to 1/G", 1, _positive_float,
        metavar="G"),
    Opt(("--srgb",), "srgb", G_OUTPUT, "apply the sRGB curve (Tachyon writes linear values)"),
    Opt(("--alpha",), "alpha", G_OUTPUT, "write an alpha channel (PNG, EXR)"),
    Opt(("-nosave",), "nosave", G_OUTPUT, "render but write no file"),
    Opt(("-cropoutput",), "cropoutput", G_OUTPUT, "write only a W x H window at X, Y", 4, _int(0),
        metavar="W H X Y"),
    Opt(("-cropoutputauto",), "cropoutputauto", G_OUTPUT, "crop the output automatically"),
    # rendering
    Opt(("--spp",), "spp", G_RENDER, "samples per pixel (default: ANTIALIASING + 1)", 1, _int(1),
        metavar="N"),
    Opt(("--seed",), "seed", G_RENDER, "random seed (default 0)", 1, _int(0), metavar="N"),
    Opt(("--variant",), "variant", G_RENDER, "Mitsuba variant: auto (the CPU, llvm_ad_rgb), "
        "llvm_ad_rgb, scalar_rgb, or cuda_ad_rgb (GPU; unverified by this project)", 1,
        _choice("auto", "llvm_ad_rgb", "cuda_ad_rgb", "scalar_rgb"), metavar="NAME"),
    Opt(("-numthreads", "--threads"), "threads", G_RENDER, "CPU threads (default: all)", 1, _int(1),
        metavar="N"),
    Opt(("--max-memory",), "max_memory", G_RENDER,
        "memory limit, e.g. 4G (default 80%% of available); bigger requests are refused", 1,
        _size, metavar="SIZE"),
    *batch_flags.options(Opt, G_RENDER, G_OUTPUT, _int),     # --workers, --scheduler, --resume
    Opt(("--progress",), "progress", G_RENDER, "show progress", const="on"),
    Opt(("--no-progress",), "progress", G_RENDER, "never show progress", const="off"),
    Opt(("--volume",), "volume", G_RENDER, "SCALARVOL model: tachyon (exact) or physical", 1,
        _choice("tachyon", "physical"), metavar="MODEL"),
    Opt(("--bvh",), "bvh", G_RENDER, "BVH build: auto (fast where the mesh has more than 4 "
        "triangles per camera sample), high (slower to build, faster to trace) or fast", 1,
        _choice("auto", "high", "fast"), metavar="MODE"),
    Opt(("--spheres",), "spheres", G_RENDER, "how rays find spheres: auto or grid (a uniform grid "
        "of them beside Embree's mesh of the rest; CPU variants) or proxies (polyhedra in that mesh)", 1,
        _choice("auto", "grid", "proxies"), metavar="MODE"),
    Opt(("--no-server",), "no_server", G_RENDER, "render in this process, not in the warm render "
        "server (also TACHYON2MI_SERVER=off; see docs/server.md)"),
    Opt(("--server",), "server", G_INFO, "status or stop: show or stop this user's render servers",
        1, _choice("status", "stop"), metavar="ACTION"),
    Opt(("--engine",), "engine", G_RENDER, "faithful (Tachyon's look, the default) or mitsuba (a scene of "
        "Mitsuba's own shapes, BSDFs and lights; docs/native.md)", 1, _choice("faithful", "mitsuba"),
        metavar="NAME"),
    Opt(("--integrator",), "integrator", G_RENDER, "--engine mitsuba: any Mitsuba integrator (path, volpath, "
        "direct, prb, aov, ...; default path, volpath where a medium needs it)", 1, metavar="NAME"),
    Opt(("--materials",), "materials", G_RENDER, "--engine mitsuba/--export: physical (built-in BSDFs, the "
        "default) or tachyon (the registered Tachyon-look BSDF)", 1, _choice("physical", "tachyon"),
        metavar="LOOK"),
    Opt(("--lights",), "lights", G_RENDER, "--engine mitsuba/--export: physical (built-in emitters, 1/d^2) "
        "or tachyon (registered falloff-free lights)", 1, _choice("physical", "tachyon"), metavar="KIND"),
    Opt(("--sensor",), "sensor", G_RENDER, "--engine mitsuba/--export: builtin (Mitsuba's sensors, the "
        "default) or tachyon (the registered sensor where none is exact: FISHEYE, ASPECTRATIO, "
        "PERSPECTIVE_DOF; docs/native-sensors.md)", 1, _choice("builtin", "tachyon"), metavar="KIND"),
    Opt(("--export",), "export", G_OUTPUT, "write the native Mitsuba scene as XML (meshes as PLY files "
        "beside it) instead of rendering", 1, metavar="FILE.xml"),
    Opt(("--stats",), "stats", G_RENDER, "print render statistics: one JSON line per frame on stderr "
        "(parse_s, compile_s, render_s, kernel_s, write_s, spp, variant, shapes, primitives, kernel_cache, ...)"),
    # information
    Opt(("--check",), "check", G_INFO, "parse and print a summary; render nothing"),
    Opt(("+V",), "verbose", G_INFO, "verbose", const=True),
    Opt(("-V",), "verbose", G_INFO, "not verbose (default)", const=False),
    Opt(("--version",), "version", G_INFO, "print versions and the libLLVM in use"),
    Opt(("--tachyon-compat",), "compat", G_INFO, "behave as Tachyon toward a caller (also run as 'tachyon')"),
    Opt(("--install-sage",), "sage", G_INFO, "make this environment's Sage run us", const="install"),
    Opt(("--uninstall-sage",), "sage", G_INFO, "undo --install-sage", const="uninstall"),
    Opt(("-h", "--help"), "help", G_INFO, "this text"),
    # no effect
    Opt(("-nobounding",), "nobounding", G_COMPAT, "Tachyon's grid switch: Mitsuba builds its own BVH"),
    Opt(("-boundthresh",), "boundthresh", G_COMPAT, "Tachyon's grid threshold: no effect here", 1,
        _int(0), metavar="N"),
    Opt(("-spaceball",), "spaceball", G_COMPAT, "refused: no Spaceball support"),
    Opt(("-spaceballport",), "spaceballport", G_COMPAT, "refused: no Spaceball support", 1,
        metavar="PORT"),
)
BY_NAME: Dict[str, Opt] = {n: o for o in OPTIONS for n in o.names}

# Options parsed but refused.  Shrink this table as features land.
NOT_SUPPORTED_YET: Dict[str, str] = {
    "cropoutput": "-cropoutput is not supported yet",
    "cropoutputauto": "-cropoutputauto is not supported yet",
}
NEVER_SUPPORTED: Dict[str, str] = {
    "spaceball": "-spaceball is not supported (no Spaceball device support)",
    "spaceballport": "-spaceballport is not supported (no Spaceball device support)",
}
# Tachyon's -format names and the file extension each gets when we choose the name.
FORMAT_EXT = {"TARGA": ".tga", "BMP": ".bmp", "PPM": ".ppm", "PPM48": ".ppm", "PSD48": ".psd",
              "RGB": ".rgb", "PNG": ".png", "EXR": ".exr", "JPEG": ".jpg"}
FORMAT_ALIASES = {"TGA": "TARGA", "SGI": "RGB", "PSD": "PSD48", "JPG": "JPEG"}
# Extensions that name a format when -format is not given; any other name (Sage's
# tmp_filename(), os.devnull, a FIFO) is written as TARGA, as Tachyon writes every file.
KNOWN_EXT = {".tga": "TARGA", ".bmp": "BMP", ".ppm": "PPM", ".psd": "PSD48", ".rgb": "RGB",
             ".png": "PNG", ".exr": "EXR", ".jpg": "JPEG", ".jpeg": "JPEG"}
SIXTEEN_BIT = ("PPM48", "PSD48")


# --------------------------------------------------------------------------- parsing


@dataclass
class Args:
    scenes: List[str] = field(default_factory=list)
    values: Dict[str, object] = field(default_factory=dict)
    notes: List[str] = field(default_factory=list)      # warnings made while parsing

    def get(self, dest: str, default=None):
        return self.values.get(dest, default)


def _looks_like_option(a: str) -> bool:
    if a in ("-", "+") or len(a) < 2 or a[0] not in "-+":
        return False
    try:
        float(a)            # "-1" or "+.5" is a value, not an option
        return False
    except ValueError:
        return True


def parse_args(argv: Sequence[str]) -> Args:
    """The command line as :class:`Args`; raises :class:`UsageError`."""
    args = Args()
    argv = list(argv)
    i = 0
    only_scenes = False
    while i < len(argv):
        a = argv[i]
        i += 1
        if only_scenes or not _looks_like_option(a):
            args.scenes.append(a)
            continue
        if a == "--":
            only_scenes = True
            continue
        inline = None
        if a.startswith("--") and "=" in a:
            a, inline = a.split("=", 1)
        opt = BY_NAME.get(a)
        if opt is None:
            # "--res" for "-res" and "-spp" for "--spp" are the likely slips.
            swapped = a[1:] if a.startswith("--") else "-" + a if a.startswith("-") else a
            hint = swapped if swapped in BY_NAME else did_you_mean(a, BY_NAME)
            raise UsageError(f"unknown option {a!r}" + (f" (did you mean {hint}?)" if hint else ""))
        if inline is not None:
            if opt.nargs != 1:
                raise UsageError(f"{a} does not take '=value'")
            raw = [inline]
        else:
            raw = argv[i:i + opt.nargs]
            if len(raw) < opt.nargs or any(_looks_like_option(r) and r in BY_NAME for r in raw):
                need = opt.metavar or f"{opt.nargs} value(s)"
                raise UsageError(f"{a} needs {need}")
            i += opt.nargs
        if opt.nargs == 0:
            value = opt.const
        else:
            try:
                vals = [opt.conv(r) for r in raw]
            except ValueError as e:
                raise UsageError(f"{a}: {e}") from None
            value = vals[0] if opt.nargs == 1 else tuple(vals)
        if opt.append:
            args.values.setdefault(opt.dest, []).append(value)
        else:
            args.values[opt.dest] = value
    return args


def overrides_from(args: Args) -> Overrides:
    keys = ("res", "aasamples", "raydepth", "shader_mode", "rescale_lights", "auto_skylight",
            "add_skylight", "skylight_samples", "highlight", "trans_max_surfaces",
            "shadow_filter", "fog_vmd", "normal_fixup", "camfile")
    kw = {k: args.values[k] for k in keys if k in args.values}
    return Overrides(trans=tuple(args.get("trans", ())), **kw)


def render_options_from(args: Args) -> RenderOptions:
    keys = ("spp", "seed", "variant", "threads", "max_memory", "progress", "volume", "bvh", "spheres",
            "engine", "integrator", "materials", "lights", "sensor")
    return RenderOptions(**{k: args.values[k] for k in keys if k in args.values})


@dataclass(frozen=True)
class OutputSpec:
    """How images are written: ``fmt`` None means "from the extension"."""
    target: Optional[str]            # -o as given
    fmt: Optional[str]
    post: str = "clamp"
    gamma: Optional[float] = None
    srgb: bool = False
    alpha: bool = False
    save: bool = True

    @property
    def bits(self) -> int:
        return 16 if self.fmt in SIXTEEN_BIT else 8


def output_spec_from(args: Args) -> OutputSpec:
    fmt = args.get("format")
    if fmt is not None:
        name = FORMAT_ALIASES.get(fmt.upper(), fmt.upper())
        if name not in FORMAT_EXT:
            # Tachyon falls back to Targa with a message (spec §1); so do we, loudly.
            hint = did_you_mean(name, FORMAT_EXT)
            args.notes.append(f"unknown -format {fmt!r}" + (f" (did you mean {hint}?)" if hint else "")
                              + "; writing TARGA as Tachyon does")
            name = "TARGA"
        fmt = name
    gamma = args.get("gamma")
    post = "normalize" if gamma is not None else args.get("post", "clamp")
    return OutputSpec(args.get("output"), fmt, post, gamma, bool(args.get("srgb")),
                      bool(args.get("alpha")), not args.get("nosave"))


def _ext_for(spec: OutputSpec) -> str:
    return FORMAT_EXT[spec.fmt] if spec.fmt else ".png"


def format_of(path: str, spec: OutputSpec) -> str:
    """The format written to ``path``: -format, else a known extension, else TARGA."""
    return spec.fmt or KNOWN_EXT.get(os.path.splitext(path)[1].lower(), "TARGA")


def output_paths(scenes: Sequence[str], spec: OutputSpec, default_stem: Optional[str] = None
                 ) -> List[str]:
    """One output path per scene (see ``-o`` in --help); raises UsageError.  Without -o,
    ``default_stem`` (compat: Tachyon's ``outfile``, TARGA's .tga) replaces the scene's."""
    target = spec.target
    ext = _ext_for(spec) if default_stem is None else FORMAT_EXT[spec.fmt or "TARGA"]
    as_dir = target is not None and (target.endswith(("/", os.sep)) or os.path.isdir(target))
    if target is not None and not as_dir and len(scenes) > 1:
        raise UsageError(f"-o {target}: several scenes need an output folder (end it with '/')")
    paths = []
    for s in scenes:
        stem = default_stem or os.path.splitext(os.path.basename(s))[0] or "scene"
        if target is None:
            p = stem + ext
        elif as_dir:
            p = os.path.join(target, stem + ext)
        else:
            p = target
        paths.append(p)
    return paths


def frame_path(path: str, index: int) -> str:
    stem, ext = os.path.splitext(path)
    return f"{stem}.{index:04d}{ext}"


# --------------------------------------------------------------------------- help and version


def help_text() -> str:
    lines = [f"usage: {PROG} SCENE [SCENE ...] [options]",
             "",
             "Render Tachyon scene files (.dat) with Mitsuba 3.  Tachyon's own flags work as in",
             "Tachyon (single dash, case-sensitive) and may come before or after the scenes.",
             "Several scenes form a batch, each written to its own file."]
    for group in (G_SCENE, G_OUTPUT, G_RENDER, G_INFO, G_COMPAT):
        lines += ["", group + ":"]
        for o in OPTIONS:
            if o.group != group:
                continue
            left = ", ".join(o.names) + (f" {o.metavar}" if o.metavar else "")
            note = ""
            if o.dest in NOT_SUPPORTED_YET:
                note = " [not supported yet]"
            text = o.help.replace("%%", "%") + note
            if len(left) > 26:
                lines += [f"  {left}", f"  {'':26}  {text}"]
            else:
                lines.append(f"  {left:26}  {text}")
    lines += ["",
              "Exit status: 0 ok, 1 scene or environment error, 2 usage error, 130 interrupted.",
              "Data files (images, volumes, INCLUDEs) resolve next to the scene file, then in the",
              "current folder.  TACHYON2MI_LLVM_SEARCH=system|wheel restricts the libLLVM search."]
    return "\n".join(lines)


def version_text() -> str:
    from importlib import metadata
    parts = [f"{PROG} {__version__}"]
    for dist in ("mitsuba", "drjit", "numpy"):
        try:
            parts.append(f"{dist} {metadata.version(dist)}")
        except metadata.PackageNotFoundError:
            parts.append(f"{dist} (not installed)")
    from .llvm import describe
    return ", ".join(parts) + f"\nCPU backend: {describe()}"


# --------------------------------------------------------------------------- the steps


def _err(msg: str) -> None:
    print(msg, file=sys.stderr)


def _parse_scene(path: str, sink: WarningSink):
    """Parse one scene (a seam the tests replace)."""
    from .parser import parse
    return parse(path, warn=sink)


def _backend():
    """(render, write_image), imported on first use (the render path only)."""
    from .imageio import write_image
    from .render import render
    return render, write_image


def _check_one(path: str, args: Args, ov: Overrides, opts: RenderOptions, verbose: bool) -> int:
    from . import memory
    from .overrides import apply
    from .summary import format_summary
    sink = WarningSink(echo=sys.stderr)
    with memory.cap(opts.max_memory):
        scene = apply(_parse_scene(path, sink), ov)
    warnings = list(scene.warnings) or sink.items
    extra = {}
    try:
        items = memory.estimate(scene)
        limit = memory.budget(opts.max_memory)
        total = sum(i.nbytes for i in items)
        over = limit is not None and (total > limit or any(i.nbytes > limit for i in items))
        extra["memory"] = (f"about {memory.format_size(total)} at 1 sample/pixel"
                           + (f" (limit {memory.format_size(limit)})" if limit else "")
                           + (": over the limit, a render would be refused" if over else ""))
    except Exception as e:          # the summary must not fail on an estimate
        extra["memory"] = f"not estimated ({e})"
    if ov.camfile:
        from .overrides import read_camfile
        extra["camfile"] = f"{len(read_camfile(ov.camfile))} frames from {ov.camfile}"
    if verbose:
        from .llvm import describe
        extra["cpu backend"] = describe()
    print(format_summary(scene, warnings, extra))
    return EXIT_OK


class _Batch:
    """Bookkeeping for several frames (scenes, or -camfile views) in one process.

    Dr.Jit caches compiled kernels for the life of the process, so frames whose traced
    code is identical (same structure, same literal constants) reuse the first frame's
    kernels; ``--stats`` reports per frame how many kernels were compiled, found in the
    in-memory cache or loaded from the on-disk cache.  A progress line ``frame k/N``
    is drawn on stderr only when it is a terminal (``--progress`` forces it,
    ``--no-progress`` hides it), never on a pipe.
    """

    def __init__(self, total: int, mode: str, stats: bool, stream=None):
        self.total = total
        self.done = 0
        self.failed: List[str] = []
        self.times: List[float] = []
        self.stats = stats
        self.stream = stream or sys.stderr
        self.mode = mode
        self.t0 = time.perf_counter()
        self._shown = False
        self._history = False

    @property
    def on(self) -> bool:
        tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        return self.total > 1 and (self.mode == "on" or (self.mode == "auto" and tty))

    # -- progress line
    def clear(self) -> None:
        if self._shown:
            self.stream.write("\r\033[K")
            self.stream.flush()
            self._shown = False

    def show(self) -> None:
        if not self.on:
            return
        el = time.perf_counter() - self.t0
        n = max(self.done, 1)
        eta = el / n * max(self.total - self.done, 0)
        bad = f", {len(self.failed)} failed" if self.failed else ""
        self.stream.write(f"\rframe {self.done}/{self.total} ({100 * self.done / max(self.total, 1):3.0f}%)"
                          f"  {el:6.1f} s, {el / n:.2f} s/frame, eta {eta:5.1f} s{bad}")
        self.stream.flush()
        self._shown = True

    def finish(self) -> None:
        if self._shown:
            self.stream.write("\n")
            self.stream.flush()
            self._shown = False

    # -- Dr.Jit kernel-cache accounting (only with --stats and the real renderer)
    def start_history(self, render, opts: RenderOptions) -> None:
        if not self.stats or self._history or getattr(render, "__module__", "") != "tachyon2mi.render":
            return
        from .render import select_variant
        select_variant(opts.variant)          # idempotent; render() calls it again
        import drjit as dr
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        self._history = True

    def kernels(self) -> Optional[dict]:
        """JIT kernels launched since the last call: compiled, memory-cached, disk-cached."""
        if not self._history:
            return None
        import drjit as dr
        counts = {"compiled": 0, "memory_cache": 0, "disk_cache": 0}
        for e in dr.kernel_history():
            if "cache_hit" not in e:
                continue                      # memset/memcpy/reductions: nothing to compile
            if not e["cache_hit"]:
                counts["compiled"] += 1
            elif e.get("cache_disk"):
                counts["disk_cache"] += 1
            else:
                counts["memory_cache"] += 1
        return counts


def _emit_stats(stats: dict) -> None:
    """``--stats``: one JSON object per frame (and one for a batch), one line, on stderr —
    never mixed with a progress line (the progress display is cleared first)."""
    import json
    sys.stderr.write(json.dumps(stats, default=str, separators=(",", ":")) + "\n")
    sys.stderr.flush()


def _render_one(path: str, out: str, spec: OutputSpec, ov: Overrides, opts: RenderOptions,
                args: Args, verbose: Optional[bool], batch: Optional[_Batch] = None,
                report=None) -> int:
    """Parse, render, write one scene; ``report`` (:mod:`.compat`) owns what is printed."""
    from . import memory
    from .overrides import frames
    batch = batch or _Batch(1, "off", bool(args.get("stats")))
    sink = RenderSink(echo=sys.stderr if report is None else report.warnings, loud=bool(verbose))
    t0 = time.perf_counter()
    with memory.cap(opts.max_memory):
        scene = _parse_scene(path, sink)
    scenes = frames(scene, ov)
    parse_s = time.perf_counter() - t0
    if report is not None:
        report.parsed(path, scene, parse_s)
    if len(scenes) > 1:                       # -camfile: each view is a frame of the batch
        batch.total += len(scenes) - 1
    render, write_image = _backend()
    batch.start_history(render, opts)
    batch.kernels()                           # drop what ran before this frame
    for k, sc in enumerate(scenes):
        tf = time.perf_counter()
        memory.check_scene(sc, opts)
        result = render(sc, opts, warn=sink)
        target = out if ov.camfile is None else frame_path(out, k)
        tw = time.perf_counter()
        if spec.save:
            alpha = result.alpha if spec.alpha else None
            if spec.alpha and alpha is None:
                _err(f"{PROG}: warning: the renderer gave no alpha channel; writing none")
            write_image(target, result.image, format_of(target, spec), bits=spec.bits, srgb=spec.srgb,
                        alpha=alpha, post=spec.post, gamma=spec.gamma, protect=path)
        now = time.perf_counter()
        # the parse belongs to the first view of a -camfile file
        frame_s = now - tf + (parse_s if k == 0 else 0.0)
        batch.times.append(frame_s)
        batch.done += 1
        if args.get("stats"):
            stats = dict(getattr(result, "stats", {}) or {})
            if k == 0:
                stats.setdefault("parse_s", parse_s)
            stats.setdefault("write_s", now - tw)
            stats["frame_s"] = frame_s
            if batch.total > 1:
                stats["frame"] = f"{batch.done}/{batch.total}"
            kern = batch.kernels()
            if kern is not None:
                stats["kernels"] = kern
                # warm: every kernel came from Dr.Jit's memory or disk cache
                # scalar variants compile no kernels: there is no cache to speak of
                stats["kernel_cache"] = ("none" if stats.get("variant", "").startswith("scalar")
                                         else "cold" if kern["compiled"] else "warm")
            _emit_stats({"target": target, **stats})
        if report is not None:
            report.frame(dict(getattr(result, "stats", {}) or {}, write_s=now - tw))
        elif verbose or (verbose is None and sys.stderr.isatty()):
            # a line for a person watching; a caller's pipe gets none unless +V asks
            what = target if spec.save else "(not saved)"
            _err(f"{path} -> {what} ({time.perf_counter() - t0:.2f} s)")
        batch.show()
        if batch.on and k + 1 < len(scenes):
            batch.clear()
    if verbose and report is None:
        from .llvm import describe
        _err(f"{PROG}: CPU backend: {describe()}")
    return EXIT_OK


def _check_writable(scene: str, out: str, target: str) -> None:
    """Fail before rendering (minutes) rather than after: the output must be writable."""
    if os.path.exists(out) and os.path.exists(scene) and os.path.samefile(scene, out):
        raise UsageError(f"the output {out!r} is the input scene; choose another -o")
    folder = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(folder):
        if not target.endswith(("/", os.sep)):
            raise SceneError("cannot write: the folder does not exist", file=out)
        try:                         # "-o renders/" asks for that folder
            os.makedirs(folder, exist_ok=True)
        except OSError as e:
            raise SceneError(f"cannot create the output folder: {e.strerror}", file=folder) from None
    if os.path.isdir(out):
        raise SceneError("cannot write: it is a folder", file=out)
    # a device or FIFO is written through (imageio.write_image): its folder does not matter
    if not os.access(out if os.path.exists(out) and not os.path.isfile(out) else folder, os.W_OK):
        raise SceneError("cannot write: permission denied", file=out)


def _run(args: Args, report=None) -> int:
    """Everything after parsing the command line; ``report``: see :func:`_render_one`."""
    if args.get("sage"):
        from .sage import install_command
        return install_command(args.get("sage"))
    if args.get("help"):
        print(help_text())
        return EXIT_OK
    if args.get("version"):
        print(version_text())
        return EXIT_OK
    if args.get("server"):
        from .client import server_command
        return server_command(args.get("server"))
    for dest, msg in {**NEVER_SUPPORTED, **NOT_SUPPORTED_YET}.items():
        if dest in args.values:
            raise UsageError(msg)
    if not args.scenes:
        raise UsageError("no scene file given")
    batch_flags.check(args, UsageError)
    ov = overrides_from(args)
    opts = render_options_from(args)
    spec = output_spec_from(args)
    for note in args.notes:
        _err(f"{PROG}: warning: {note}")
    verbose = args.get("verbose")          # None: default, True: +V, False: -V (quiet)
    if args.get("check"):
        status = EXIT_OK
        for n, path in enumerate(args.scenes):
            if n:
                print()
            try:
                _check_one(path, args, ov, opts, bool(verbose))
            except SceneError as e:
                _err(e.format())
                status = EXIT_SCENE
        return status
    native_only = [n for n in ("integrator", "materials", "lights", "sensor") if n in args.values]
    if native_only and opts.engine != "mitsuba" and not args.get("export"):
        raise UsageError(f"--{native_only[0]} needs --engine mitsuba (or --export)")
    if args.get("export"):
        from .native.export import export_command
        return export_command(args, ov, opts, verbose)
    outs = output_paths(args.scenes, spec, None if report is None else report.default_stem)
    if spec.save:
        from .imageio import format_for
        for path, out in zip(args.scenes, outs):
            try:
                fmt = format_for(out, format_of(out, spec), spec.bits)
            except ValueError as e:
                raise UsageError(str(e)) from None
            if spec.alpha and not fmt.alpha:
                raise UsageError(f"--alpha: {fmt.name} has no alpha channel (use PNG or EXR)")
            _check_writable(path, out, str(args.get("output") or ""))
    if (status := batch_flags.dispatch(args, outs, spec, ov, opts, verbose)) is not None:
        return status                     # --resume found nothing to do, or a cluster batch ran
    # A batch keeps going after a bad frame: the error is printed, the other frames are
    # still rendered and written, and the exit status is 1.
    status = EXIT_OK
    batch = _Batch(len(args.scenes), opts.progress, bool(args.get("stats")))
    try:
        for path, out in zip(args.scenes, outs):
            batch.clear()
            try:
                _render_one(path, out, spec, ov, opts, args, verbose, batch, report)
            except SceneError as e:           # includes NotSupported and LLVMError
                batch.clear()
                if report is not None and report.failed(path, e):
                    continue                  # a parse error, told Tachyon's way (stdout, status 0)
                _err(e.format())
                status = EXIT_SCENE
                batch.failed.append(path)
                batch.done += 1
                batch.show()
    finally:
        batch.finish()
    if batch.total > 1 and args.get("stats") and batch.times:
        t = batch.times
        summary = {"target": "batch", "frames": len(t), "failed": len(batch.failed),
                   "total_s": time.perf_counter() - batch.t0, "first_frame_s": t[0]}
        if len(t) > 1:
            summary["later_frame_mean_s"] = sum(t[1:]) / (len(t) - 1)
        _emit_stats(summary)
    if batch.failed and batch.total > 1:
        _err(f"{PROG}: {len(batch.failed)} of {batch.total} frames failed: "
             + ", ".join(batch.failed))
    return status


def console_main(exit: Callable[[int], None] = os._exit) -> int:
    """The ``tachyon2mi`` command and ``python -m tachyon2mi`` in-process (the client's
    fallback, and what a render server's worker runs, with its own ``exit``): :func:`main`
    in a process of its own, which may skip what only library users need (``render.LEAN_START``)."""
    from . import memory, render
    render.LEAN_START = True
    memory.return_freed_memory_promptly()
    rc = main()
    # every output is written, closed and renamed by now, and Dr.Jit writes its kernel cache
    # as it compiles: skip the interpreter's teardown of Mitsuba and Dr.Jit (~0.08 s here)
    sys.stdout.flush()
    sys.stderr.flush()
    exit(rc)


def main(argv: Optional[Sequence[str]] = None, prog: Optional[str] = None) -> int:
    """Run the command line; returns the exit status (never raises, never a traceback).
    ``prog``: the name run (default ``sys.argv[0]``); ``tachyon`` selects :mod:`.compat`."""
    argv = sys.argv[1:] if argv is None else list(argv)
    prog = os.path.basename(sys.argv[0] if prog is None else prog)
    from . import compat
    if compat.wanted(prog, argv):
        return compat.main(argv, prog)
    return guarded(lambda: _run(parse_args(argv)))


def guarded(step: Callable[[], int], prog: str = PROG) -> int:
    """``step()``'s exit status, every failure turned into one line on stderr."""
    try:
        return step()
    except Exception as e:
        if not from_ctrl_c(e):
            return _failure(e, prog)
        _err(f"{PROG}: interrupted")
        return EXIT_INTERRUPT
    except KeyboardInterrupt:
        _err(f"{PROG}: interrupted")
        return EXIT_INTERRUPT


def _failure(e: Exception, prog: str) -> int:
    """The one line and exit status of a failure that is not a Ctrl-C."""
    try:
        raise e
    except UsageError as e:
        _err(f"{PROG}: error: {e}\nTry '{prog} {'-help' if prog != PROG else '--help'}' for the options.")
        return EXIT_USAGE
    except SceneError as e:
        _err(e.format())
        return EXIT_SCENE
    except BrokenPipeError:           # e.g. `tachyon2mi --check big.dat | head`
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())   # no second error when Python flushes
        except (OSError, ValueError):
            pass
        return EXIT_SCENE
    except ImportError as e:
        name = getattr(e, "name", None) or str(e)
        _err(f"{PROG}: error: a required module is missing: {name} "
             f"(install with: pip install tachyon2mi)")
        return EXIT_SCENE
    except MemoryError:
        _err(f"{PROG}: error: out of memory (try --max-memory, a smaller -res or fewer samples)")
        return EXIT_SCENE
    except OSError as e:
        where = f"{e.filename}: " if getattr(e, "filename", None) else ""
        _err(f"{where}error: {e.strerror or e}")
        return EXIT_SCENE
    except ValueError as e:           # e.g. the image writer refusing a format/alpha combination
        _err(f"{PROG}: error: {e}")
        return EXIT_SCENE
    except Exception as e:            # a bug of ours: still no traceback unless asked for
        if os.environ.get("TACHYON2MI_TRACEBACK"):
            raise
        _err(f"{PROG}: internal error: {type(e).__name__}: {e} (please report it; "
             f"set TACHYON2MI_TRACEBACK=1 for the traceback)")
        return EXIT_SCENE


if __name__ == "__main__":
    raise SystemExit(main())
