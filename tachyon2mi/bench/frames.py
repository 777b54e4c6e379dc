"""A batch of frames: ``tachyon2mi frames/*.dat -o DIR/ --stats`` in one process against
one tachyon-nox process per frame.

The frames come from ``scenes/gen_frames.py`` (atoms of one scene jittered per frame,
everything else byte-identical).  Reported: our first frame and the mean of the later
ones (``frame_s`` and ``render_s`` from ``--stats``), how many Dr.Jit kernels each frame
compiled or found in a cache, the batch's wall time per frame, the mean tachyon-nox
process per frame (2 threads), and the conformance check of three frames
(:func:`tachyon2mi.conformance.check_scene`, with Tachyon's noise floor).  For
comparison the first ``solo_n`` frames are also rendered as one process each.
"""
from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import List, Optional

from . import common as C


def _frames_module():
    sys.path.insert(0, str(C.REPO / "scenes"))
    try:
        import gen_frames
    finally:
        sys.path.pop(0)
    return gen_frames


def parse_stats(text: str) -> List[dict]:
    """The ``--stats`` objects (one JSON line per frame, and one with target "batch")."""
    return [o for o in C.conf.stats_objects(text) if "target" in o]


def run(src: Path, n: int, res: Optional[tuple], out: Optional[Path], seed: int = 1,
        check: int = 3, timeout: float = 1800, solo_n: int = 5) -> dict:
    gf = _frames_module()
    with tempfile.TemporaryDirectory(prefix="t2mi-frames-") as d:
        paths = gf.write_frames(str(src), n, d + "/in", seed)
        extra = ["-res", str(res[0]), str(res[1])] if res else []
        cmd = [sys.executable, "-m", "tachyon2mi", *paths, "-o", d + "/out/", "-format", "PPM",
               "--stats", "-V", "--threads", "2"] + extra
        t = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True, env=C.conf._package_env(),
                           timeout=timeout)
        batch_s = time.perf_counter() - t
        blocks = [b for b in parse_stats(p.stderr) if b["target"] != "batch"]
        tach = []
        for path in paths:
            w = C.Work(Path(path))
            try:
                r = w.tachyon(extra, timeout)
                tach.append(r.wall_s)
            finally:
                w.close()
        # the same frames as separate processes of ours (the first few: it is slow)
        solo = []
        for path in paths[:solo_n]:
            w = C.Work(Path(path))
            try:
                r = w.ours(extra, timeout)
                solo.append((r.wall_s, r.stats.get("render_s")))
            finally:
                w.close()
        rows = []
        for k, b in enumerate(blocks):
            kd = b.get("kernels") or {}
            rows.append(dict(frame=k, frame_s=b.get("frame_s"), render_s=b.get("render_s"),
                             compile_s=b.get("compile_s"), parse_s=b.get("parse_s"),
                             kernels_compiled=kd.get("compiled"), kernels_memory=kd.get("memory_cache"),
                             kernels_disk=kd.get("disk_cache"), tachyon_s=tach[k] if k < len(tach) else None))
        later = rows[1:]
        summary = dict(frames=n, exit=p.returncode, batch_s=batch_s, batch_per_frame_s=batch_s / n,
                       first_frame_s=rows[0]["frame_s"] if rows else None,
                       first_render_s=rows[0]["render_s"] if rows else None,
                       later_frame_mean_s=statistics.mean(r["frame_s"] for r in later) if later else None,
                       later_render_mean_s=statistics.mean(r["render_s"] for r in later) if later else None,
                       later_kernels_compiled=sum(r["kernels_compiled"] or 0 for r in later),
                       first_kernels=(rows[0]["kernels_compiled"], rows[0]["kernels_memory"],
                                      rows[0]["kernels_disk"]) if rows else None,
                       tachyon_mean_s=statistics.mean(tach) if tach else None,
                       solo_frames=len(solo),
                       solo_process_mean_s=statistics.mean(x for x, _ in solo) if solo else None,
                       solo_render_mean_s=C.median([y for _, y in solo]) if solo else None)
        summary["ratio_batch_vs_tachyon"] = C.ratio(summary["batch_per_frame_s"], summary["tachyon_mean_s"])
        summary["ratio_solo_process_vs_tachyon"] = C.ratio(summary["solo_process_mean_s"],
                                                           summary["tachyon_mean_s"])
        summary["ratio_later_frame_vs_tachyon"] = C.ratio(summary["later_frame_mean_s"], summary["tachyon_mean_s"])
        # three frames with the conformance bounds
        opt = C.conf.Options(out=str(out or Path(d) / "cmp"), res=res, floor=True)
        checks = []
        for k in sorted({0, n // 2, n - 1})[:check]:
            row = C.conf.check_scene(paths[k], opt, f"frame{k:04d}")
            checks.append({k2: row.get(k2) for k2 in ("scene", "status", "mae", "fg_mae", "floor_mae",
                                                     "floor_fg_mae", "within", "reasons")})
        summary["checks"] = checks
    C.write_table(rows, out, "frames")
    if out:
        C.write_table([{k: v for k, v in summary.items() if k != "checks"}], out, "frames_summary")
        C.write_table(checks, out, "frames_checks")
    _chart(rows, out)
    return {"rows": rows, "summary": summary}


def _chart(rows, out):
    plt = C.pyplot() if out else None
    if plt is None or not rows:
        return
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot([r["frame"] for r in rows], [r["frame_s"] for r in rows], "o-", ms=3, label="tachyon2mi frame_s (batch)")
    ax.plot([r["frame"] for r in rows], [r["render_s"] for r in rows], ".-", ms=3, label="tachyon2mi render_s")
    ax.plot([r["frame"] for r in rows], [r["tachyon_s"] for r in rows], "x-", ms=3, label="tachyon-nox process")
    ax.set_yscale("log")
    ax.set_xlabel("frame")
    ax.set_ylabel("seconds")
    ax.legend(fontsize=7)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    C.chart_note(fig, C.machine_line())
    fig.savefig(out / "frames.png", dpi=110)
    plt.close(fig)


def camera_path(scene: Path, camfile: Path, n: int = 5, res: tuple = (128, 128), start: int = 200,
                timeout: float = 900) -> List[dict]:
    """A -camfile batch (the camera moves each frame): per frame, render_s and the kernels
    compiled.  Views ``start .. start+n-1`` of ``camfile`` (distinct, moving views), then
    the last view once more as a control (same camera: its kernels are cached)."""
    with tempfile.TemporaryDirectory(prefix="t2mi-cam-") as d:
        lines = [l for l in camfile.read_text().splitlines() if l.strip()][start:start + n]
        lines.append(lines[-1])        # control: an unchanged view reuses the kernels
        cam = Path(d) / "path.cam"
        cam.write_text("\n".join(lines) + "\n")
        cmd = [sys.executable, "-m", "tachyon2mi", str(scene), "-camfile", str(cam), "-o", d + "/f.ppm",
               "-res", str(res[0]), str(res[1]), "--stats", "-V", "--threads", "2"]
        p = subprocess.run(cmd, capture_output=True, text=True, env=C.conf._package_env(),
                           timeout=timeout, cwd=str(scene.parent))
    rows = []
    for k, b in enumerate(x for x in parse_stats(p.stderr) if x["target"] != "batch"):
        m = b.get("kernels") or {}
        rows.append(dict(view=k, render_s=b.get("render_s"), kernels_compiled=m.get("compiled"),
                         kernels_memory=m.get("memory_cache"), kernels_disk=m.get("disk_cache")))
    return rows
