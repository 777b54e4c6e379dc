"""``python -m tachyon2mi.bench``: tachyon2mi against tachyon-nox, side by side in one run.

Parts (``--parts``, comma-separated; default all):

* ``scenes``   per scene: tachyon-nox whole process (2 threads), our whole process
  (``python -m tachyon2mi SCENE -o ... --stats``), our ``render_s``, the ratios and the
  conformance error (:mod:`tachyon2mi.bench.scenes`);
* ``accuracy`` error against a converged reference versus time (:mod:`.accuracy`);
* ``scaling``  parse time, render_s and peak memory against the primitive count (:mod:`.scaling`);
* ``minimal``  features used / compiled per scene and the cost of one feature forced on
  (:mod:`.minimal`);
* ``frames``   a 50-frame batch in one process against one tachyon-nox per frame (:mod:`.frames`);
* ``parse``    parse MB/s and peak memory of the 10⁶-sphere file and balls.dat, fresh
  processes, tachyon-nox's parse time beside it (:mod:`.parse_bench`);
* ``cluster``  a 200-frame batch serial, on ``--workers 2`` and as tachyon-nox processes, and
  the scaling it predicts; its table goes into docs/cluster.md (:mod:`.cluster`);
* ``startup``  whole processes of small scenes, first and later invocations (the render
  server) and in-process, against tachyon-nox in interleaved pairs (:mod:`.startup`);
* ``native``   the native Mitsuba target against the faithful engine and tachyon-nox for
  10³…10⁶ spheres, per phase and whole process, wall and CPU seconds, peak memory; its table
  goes into docs/native-bench.md with ``--native-doc`` (:mod:`.native`);
* ``compile``  CPU seconds of the sphere grid and the pixel mask of the 10⁶-sphere file, in
  a fresh process, against the 0.5 s target (:mod:`.compile_phase`);
* ``sage``     Sage's ``--long`` doctests of its Tachyon interface with passagemath's tachyon,
  tachyon-nox and tachyon2mi as Sage's ``tachyon``, interleaved rounds (``--sage-python``;
  skipped with the reason where no Sage is found; :mod:`.sage_doctests`);
* ``deep_rays`` Sage's cotangent spheres (AA 4, RAYDEPTH 12), whole processes against
  tachyon-nox in interleaved pairs, wall and CPU seconds (:mod:`.deep_rays`).

Times are medians of ``--repeat`` runs; every part runs once untimed first or reuses
Dr.Jit's on-disk kernel cache (``~/.drjit``), so the kernels are warm.  With ``--out DIR``
each part writes ``DIR/<part>.csv``, ``.json`` and a PNG chart (when matplotlib is
installed; without it the data is still written and the run says so), and
``DIR/report.md`` collects the markdown tables.  The load average is printed with each
part: other processes on the machine skew the times.

Every run first prints the machine: the CPU model, its SIMD width (AVX2: 8 float32 lanes,
AVX-512: 16) and the target and vector width Dr.Jit's LLVM backend compiles for.  With
``--write-docs PAGE`` each part's table also goes into that page's generated section named
``python -m tachyon2mi.bench --parts PART`` (:mod:`tachyon2mi.docs_tables`), headed by the
exact command line and the machine: ``python -m tachyon2mi.bench --parts scenes --corpus
--repeat 3 --write-docs docs/performance.md`` regenerates docs/performance.md's scene table.

Quick run: ``python -m tachyon2mi.bench --parts scenes --scenes fog,2balls --repeat 1``.
Why a render compiles kernels again: ``python -m tachyon2mi.bench.kernels A.dat B.dat ...``.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import shlex
import shutil
import sys
import time
from pathlib import Path

from . import common as C

PARTS = ("scenes", "accuracy", "scaling", "minimal", "frames", "parse", "cluster", "startup", "native", "sage",
         "compile", "deep_rays")


def _res(s: str):
    try:
        w, h = s.lower().split("x")
        return int(w), int(h)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH, e.g. 128x128, found {s!r}") from None


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m tachyon2mi.bench", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--parts", default=",".join(PARTS), help=f"comma-separated: {', '.join(PARTS)}")
    p.add_argument("--scenes", default=None,
                   help="comma-separated scene names or paths for 'scenes' and 'minimal' "
                        "(default: every Tachyon example)")
    p.add_argument("--exclude", default="", help="comma-separated scene names to leave out")
    p.add_argument("--corpus", nargs="?", const=str(C.CORPUS), default=None, metavar="DIR",
                   help=f"add the scenes of a corpus folder (default {C.CORPUS})")
    p.add_argument("--out", type=Path, default=None, help="folder for CSV/JSON/PNG and report.md")
    p.add_argument("--repeat", type=int, default=3, help="median of N (default 3)")
    p.add_argument("--res", type=_res, default=None, help="-res WxH for the 'scenes' part (default: the scene's)")
    p.add_argument("--accuracy-scenes", default=",".join(__import__(
        "tachyon2mi.bench.accuracy", fromlist=["x"]).DEFAULT_SCENES))
    p.add_argument("--accuracy-res", type=_res, default=(128, 128))
    p.add_argument("--ref-aa", type=int, default=255, help="reference -aasamples (default 255: 256 spp)")
    p.add_argument("--max-samples", type=int, default=64, help="largest samples/pixel on the curves")
    p.add_argument("--max-n", type=float, default=1e6, help="cap on the scaling sizes (default 1e6)")
    p.add_argument("--scaling-max", type=float, default=0,
                   help="add the large scaling sizes up to this (1e7: 10^7 spheres; default none)")
    p.add_argument("--scaling-doc", type=Path, default=None,
                   help="write the scaling table into this Markdown page between its markers")
    p.add_argument("--kinds", default="spheres,cylinders,triangles")
    p.add_argument("--scaling-res", type=_res, default=(256, 256))
    p.add_argument("--minimal-res", type=_res, default=(256, 256),
                   help="resolution of the 'minimal' renders (default 256x256)")
    p.add_argument("--minimal-max-spp", type=int, default=0,
                   help="cap the samples per pixel of the 'minimal' renders (default 0: the scene's)")
    p.add_argument("--frames-src", type=Path, default=C.CORPUS / "vmd_gammps_DPP.dat")
    p.add_argument("--frames", type=int, default=50)
    p.add_argument("--frames-res", type=_res, default=None)
    p.add_argument("--cluster-frames", type=int, default=200, help="frames of the 'cluster' part (200)")
    p.add_argument("--cluster-workers", type=int, default=2, help="local workers of the 'cluster' part (2)")
    p.add_argument("--no-doc", action="store_true", help="'cluster': do not write docs/cluster.md")
    p.add_argument("--startup-scenes", default="null,2balls", help="scenes of the 'startup' part")
    p.add_argument("--startup-pairs", type=int, default=7,
                   help="interleaved pairs per median in 'startup' (default 7; first invocations: --repeat)")
    p.add_argument("--sage-python", default=None, metavar="PYTHON",
                   help="the Python of a Sage environment for 'sage' (default $TACHYON2MI_SAGE_PYTHON, "
                        "else this Python if it has Sage)")
    p.add_argument("--sage-rounds", type=int, default=1,
                   help="interleaved rounds of the 'sage' part (default 1: each is 20-60 s per program)")
    p.add_argument("--timeout", type=float, default=600, help="seconds per render")
    p.add_argument("--parse-n", type=int, default=1_000_000,
                   help="spheres in the 'parse' part's generated file (default 10^6)")
    p.add_argument("--native-max", type=float, default=1e6,
                   help="'native': the largest sphere count (default 1e6)")
    p.add_argument("--native-doc", type=Path, default=None, metavar="PAGE",
                   help="'native': write its table into PAGE (e.g. docs/native-bench.md)")
    p.add_argument("--deep-pairs", type=int, default=3, help="interleaved pairs in 'deep_rays' (default 3)")
    p.add_argument("--write-docs", type=Path, default=None, metavar="PAGE",
                   help="write each part's table into PAGE's generated section (e.g. docs/performance.md)")
    return p


def docs_section(part: str) -> str:
    """The name of a part's generated section: the command that regenerates it."""
    return f"python -m tachyon2mi.bench --parts {part}"


def _scene_list(a) -> list:
    if a.scenes:
        out = []
        for name in a.scenes.split(","):
            p = C.find_scene(name.strip())
            if p is None:
                raise SystemExit(f"bench: no scene {name!r} (not a file, not an example or corpus name)")
            out.append(p)
    else:
        out = C.example_scenes()
    if a.corpus:
        out += sorted(Path(a.corpus).glob("*.dat"))
    skip = {s.strip() for s in a.exclude.split(",") if s.strip()}
    return [p for p in out if p.stem not in skip]


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    a = parser().parse_args(argv)
    parts = [s.strip() for s in a.parts.split(",") if s.strip()]
    bad = [s for s in parts if s not in PARTS]
    if bad:
        print(f"bench: unknown part(s) {', '.join(bad)}; choose from {', '.join(PARTS)}", file=sys.stderr)
        return 2
    if shutil.which(C.TACHYON) is None:
        print(f"bench: {C.TACHYON} not found (apt-get install tachyon-bin-nox)", file=sys.stderr)
        return 2
    if a.out:
        a.out.mkdir(parents=True, exist_ok=True)
        if C.pyplot() is None:
            print("bench: " + C.NO_MPL)
    command = "python -m tachyon2mi.bench " + " ".join(shlex.quote(x) for x in argv)
    print(f"== {command}\n== {C.machine_line()}", flush=True)
    report = [f"# tachyon2mi benchmark\n\n{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
              f"{C.machine_line()}, {C.load()}, repeat {a.repeat}\n"]

    def section(title, body, part=None):
        """Print a part's table, add it to report.md, and with --write-docs to the page
        (under the part's section name; a part that passes no name is not written)."""
        text = f"\n## {title}\n\n({C.load()})\n\n{body}\n"
        print(text, flush=True)
        report.append(text)
        if a.write_docs and part:
            from .. import docs_tables
            docs_tables.write_section(a.write_docs, docs_section(part), docs_tables.header(
                command, f"{C.drjit_target()}. {title}.") + body)
            print(f"wrote the {part} table into {a.write_docs}", flush=True)

    # whole-process timings should see the package as an install leaves it: with bytecode
    # (an editable install under PYTHONDONTWRITEBYTECODE=1 would recompile ~30 modules,
    # ~0.1 s, in every timed process)
    import compileall
    compileall.compile_dir(str(Path(__file__).resolve().parent.parent), quiet=1)
    t_all = time.perf_counter()
    if "scenes" in parts:
        from . import scenes
        print(f"== scenes ({C.load()})", flush=True)
        t = time.perf_counter()
        rows = scenes.run(_scene_list(a), a.repeat, a.res, a.out, a.timeout)
        section(f"Per scene ({'res ' + 'x'.join(map(str, a.res)) if a.res else 'scene resolution'}, "
                f"median of {a.repeat}, {time.perf_counter() - t:.0f} s)",
                C.markdown(rows, scenes.COLS), "scenes")
    if "accuracy" in parts:
        from . import accuracy
        print(f"== accuracy ({C.load()})", flush=True)
        t = time.perf_counter()
        paths = [C.find_scene(s.strip()) for s in a.accuracy_scenes.split(",") if s.strip()]
        rows = accuracy.run([p for p in paths if p], a.accuracy_res, a.ref_aa, a.out, 1,
                            a.max_samples, a.timeout)
        section(f"Speed against accuracy ({'x'.join(map(str, a.accuracy_res))}; reference: tachyon-nox "
                f"-aasamples {a.ref_aa}; {time.perf_counter() - t:.0f} s)", C.markdown(rows, accuracy.COLS), "accuracy")
    if "scaling" in parts:
        from . import scaling
        print(f"== scaling ({C.load()})", flush=True)
        t = time.perf_counter()
        rows = scaling.run([k.strip() for k in a.kinds.split(",") if k.strip()], int(a.max_n),
                           a.scaling_res, a.out, max(a.timeout, 1800 if a.scaling_max else 900),
                           int(a.scaling_max))
        from .parse_bench import cpu_header
        title = (f"Scaling ({'x'.join(map(str, a.scaling_res))}, 1 spp, one fresh process each; "
                 f"{cpu_header()}; {time.perf_counter() - t:.0f} s)")
        section(title, C.markdown(rows, scaling.COLS), "scaling")
        if a.scaling_doc:
            scaling.write_doc(a.scaling_doc, f"{title}, {C.load()}:\n\n{C.markdown(rows, scaling.COLS)}")
    if "minimal" in parts:
        from . import minimal
        print(f"== minimal ({C.load()})", flush=True)
        t = time.perf_counter()
        rows = minimal.run(_scene_list(a), a.repeat, a.minimal_res, a.out, a.timeout, a.minimal_max_spp)
        section(f"Minimal models ({'x'.join(map(str, a.minimal_res))}, scene spp"
                f"{f' capped at {a.minimal_max_spp}' if a.minimal_max_spp else ''}, median of {a.repeat}; "
                f"{time.perf_counter() - t:.0f} s)", C.markdown(minimal.table_rows(rows), minimal.COLS), "minimal")
    if "frames" in parts:
        from . import frames
        print(f"== frames ({C.load()})", flush=True)
        t = time.perf_counter()
        res = frames.run(a.frames_src, a.frames, a.frames_res, a.out)
        s = res["summary"]
        body = "\n".join(f"* {k}: {C.fmt(v) if not isinstance(v, list) else json.dumps(v, default=str)}"
                         for k, v in s.items())
        cam = C.EXAMPLES / "2balls.cam"
        if cam.exists():
            rows = frames.camera_path(C.EXAMPLES / "2balls.dat", cam)
            body += ("\n\nA camera path (2balls.dat -camfile, 5 moving views of 2balls.cam, 128x128, "
                     "then the 5th view again): kernels compiled per view\n\n" + C.markdown(rows, [
                         ("view", "view", "{}"), ("render_s", "render_s", "{:.3f}"),
                         ("kernels compiled", "kernels_compiled", "{}"),
                         ("from memory cache", "kernels_memory", "{}"),
                         ("from disk cache", "kernels_disk", "{}")]))
            C.write_table(rows, a.out, "camera_path")
        section(f"Batch of {a.frames} frames from {a.frames_src.name} ({time.perf_counter() - t:.0f} s)", body,
                "frames")
    if "parse" in parts:
        from . import parse_bench
        print(f"== parse ({C.load()})", flush=True)
        t = time.perf_counter()
        rows = parse_bench.run(a.parse_n, 1, a.repeat, a.out)
        section(f"Parsing ({parse_bench.cpu_header()}; median of {a.repeat} fresh processes; "
                f"{time.perf_counter() - t:.0f} s)", C.markdown(rows, parse_bench.COLS), "parse")
    if "cluster" in parts and importlib.util.find_spec("distributed") is None:
        print("bench: the cluster part needs dask.distributed (pip install 'tachyon2mi[cluster]'): skipped")
    elif "cluster" in parts:
        from . import cluster
        print(f"== cluster ({C.load()})", flush=True)
        t = time.perf_counter()
        res = cluster.run(a.frames_src, a.cluster_frames, a.cluster_workers, a.out)
        body = cluster.markdown(res, a.frames_src)
        if not a.no_doc:
            cluster.write_doc(body)
        section(f"Batch of {a.cluster_frames} frames on a cluster ({time.perf_counter() - t:.0f} s)", body)
    if "startup" in parts:
        from . import startup
        print(f"== startup ({C.load()})", flush=True)
        t = time.perf_counter()
        rows = startup.run([s.strip() for s in a.startup_scenes.split(",") if s.strip()],
                           a.startup_pairs, a.repeat, a.out, a.timeout)
        section(f"Start-up, whole processes ({startup.cpu()}; medians of interleaved pairs; "
                f"{time.perf_counter() - t:.0f} s)", C.markdown(rows, startup.COLS))
    if "native" in parts:
        from . import native
        print(f"== native ({C.load()})", flush=True)
        t = time.perf_counter()
        rows = native.run(a.native_max, a.out, a.timeout)
        from .. import docs_tables
        title = (f"Native target, faithful engine and tachyon-nox ({docs_tables.machine().describe()}; "
                 f"512x512, 1 spp; {time.perf_counter() - t:.0f} s)")
        body = native.markdown(rows)
        section(title, body, "native")
        if a.native_doc:
            docs_tables.write_section(a.native_doc, docs_section("native"), docs_tables.header(
                command, f"{C.drjit_target()}. {title}; {C.load()}.") + body)
            print(f"wrote the native table into {a.native_doc}", flush=True)
    if "compile" in parts:
        from . import compile_phase
        print(f"== compile ({C.load()})", flush=True)
        t = time.perf_counter()
        rows = compile_phase.run(a.parse_n, 1, a.repeat, a.out)
        from .parse_bench import cpu_header
        section(f"Compile steps that grow with the sphere count ({cpu_header()}; CPU seconds, "
                f"median of {a.repeat} in one fresh process; {time.perf_counter() - t:.0f} s)",
                C.markdown(rows, compile_phase.COLS))
    if "sage" in parts:
        from . import sage_doctests
        print(f"== sage ({C.load()})", flush=True)
        t = time.perf_counter()
        rows = sage_doctests.run(a.sage_python, a.sage_rounds, a.out)
        if rows:
            from .startup import cpu as _cpu
            section(f"Sage's --long doctests of its Tachyon interface ({_cpu()}; medians of interleaved "
                    f"rounds; {time.perf_counter() - t:.0f} s)",
                    C.markdown(rows, sage_doctests.COLS) + "\n\n" + sage_doctests.verdict(rows))
    if "deep_rays" in parts:
        from . import deep_rays, startup
        print(f"== deep_rays ({C.load()})", flush=True)
        t = time.perf_counter()
        rows = deep_rays.run(a.deep_pairs, timeout=a.timeout)
        section(f"Deep ray trees, whole processes ({startup.cpu()}; medians of {a.deep_pairs} "
                f"interleaved pairs; {time.perf_counter() - t:.0f} s)", C.markdown(rows, deep_rays.COLS), "deep_rays")
    report.append(f"\ntotal {time.perf_counter() - t_all:.0f} s\n")
    if a.out:
        (a.out / "report.md").write_text("".join(report))
        print(f"wrote {a.out}/report.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
