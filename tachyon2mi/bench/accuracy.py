"""Speed against accuracy for antialiased / DOF / AO / volume scenes.

At a reduced resolution (default 128x128), each scene is rendered by tachyon-nox at
increasing ``-aasamples`` and by us at increasing ``--spp``.  The error of each render
is the mean absolute difference (``mae``, 1/255 units, :func:`tachyon2mi.conformance.compare`)
against a *converged reference*: tachyon-nox at ``-aasamples REF`` (default 255, i.e. 256
samples per pixel).  Two checks go with it: Tachyon's own ``-aasamples REF`` render with
another jitter stream (``-numthreads 1``) against the reference gives the reference's noise,
and our render at ``--spp REF+1`` against it shows what we converge to (our bias).
Our runs are warm: each configuration runs once untimed first (Dr.Jit's disk cache).
"""
from __future__ import annotations

from pathlib import Path
from typing import List, Optional

from . import common as C

DEFAULT_SCENES = ["fog", "sc98ao", "dnadof", "engine", "vmd_gammps_DPP"]
TACHYON_AA = [0, 1, 3, 7, 15, 31, 63]
OUR_SPP = [1, 2, 4, 8, 16, 32, 64]


def run(scenes: List[Path], res: tuple, ref_aa: int, out: Optional[Path], repeat: int = 1,
        max_samples: int = 64, timeout: float = 600) -> List[dict]:
    rows = []
    base = ["-res", str(res[0]), str(res[1])]
    for path in scenes:
        w = C.Work(path)
        try:
            ref = w.tachyon(base + ["-aasamples", str(ref_aa)], timeout)
            if ref.image is None:
                rows.append(dict(scene=path.stem, renderer="tachyon-nox", samples=ref_aa + 1,
                                 error=ref.error))
                print(f"  {path.stem}: reference failed: {ref.error}")
                continue
            noise = w.tachyon(base + ["-aasamples", str(ref_aa), "-numthreads", "1"], timeout)
            m = w.compare(ref, noise)
            rows.append(dict(scene=path.stem, renderer="tachyon-nox (reference noise)",
                             samples=ref_aa + 1, wall_s=noise.wall_s, mae=m and m["mae"]))
            for aa in [a for a in TACHYON_AA if a + 1 <= max_samples]:
                runs = [w.tachyon(base + ["-aasamples", str(aa)], timeout) for _ in range(repeat)]
                m = w.compare(ref, runs[-1])
                rows.append(dict(scene=path.stem, renderer="tachyon-nox", samples=aa + 1,
                                 wall_s=C.median([r.wall_s for r in runs]),
                                 trace_s=C.median([C.tachyon_times(r.log)["trace_s"] for r in runs]),
                                 mae=m and m["mae"]))
            for spp in [s for s in OUR_SPP if s <= max_samples] + [ref_aa + 1]:
                # untimed first run: each new --spp/-res traces new kernels (the literal sample
                # count); it puts them into Dr.Jit's disk cache so the timed runs are warm
                w.ours(base + ["--spp", str(spp)], timeout)
                runs = [w.ours(base + ["--spp", str(spp)], timeout) for _ in range(repeat)]
                m = w.compare(ref, runs[-1])
                rows.append(dict(scene=path.stem,
                                 renderer="tachyon2mi" if spp <= max_samples else "tachyon2mi (converged check)",
                                 samples=spp, wall_s=C.median([r.wall_s for r in runs]),
                                 render_s=C.median([r.stats.get("render_s") for r in runs]),
                                 mae=m and m["mae"], error=runs[-1].error))
        finally:
            w.close()
        for r in rows:
            if r["scene"] == path.stem:
                print("  " + "  ".join(f"{k}={C.fmt(v)}" for k, v in r.items() if v is not None), flush=True)
    C.write_table(rows, out, "accuracy")
    _charts(rows, out)
    return rows


COLS = [("scene", "scene", "{}"), ("renderer", "renderer", "{}"), ("samples/px", "samples", "{}"),
        ("wall s", "wall_s", "{:.2f}"), ("render_s", "render_s", "{:.3f}"),
        ("Tachyon trace s", "trace_s", "{:.3f}"), ("mae vs reference /255", "mae", "{:.3f}")]


def _charts(rows, out):
    plt = C.pyplot() if out else None
    if plt is None:
        return
    for scene in dict.fromkeys(r["scene"] for r in rows):
        rs = [r for r in rows if r["scene"] == scene and r.get("mae") is not None]
        t = [r for r in rs if r["renderer"] == "tachyon-nox"]
        o = [r for r in rs if r["renderer"] == "tachyon2mi"]
        if not t and not o:
            continue
        fig, ax = plt.subplots(figsize=(5, 4))
        if t:
            ax.plot([r["wall_s"] for r in t], [r["mae"] for r in t], "o-", label="tachyon-nox (process wall)")
        if o:
            ax.plot([r["render_s"] or r["wall_s"] for r in o], [r["mae"] for r in o], "s-",
                    label="tachyon2mi (render_s)")
            ax.plot([r["wall_s"] for r in o], [r["mae"] for r in o], "s--", alpha=0.5,
                    label="tachyon2mi (process wall)")
        for r in t + o:
            ax.annotate(str(r["samples"]), (r.get("render_s") or r["wall_s"], r["mae"]), fontsize=6)
        ax.set_xscale("log")
        ax.set_yscale("symlog", linthresh=0.05)
        ax.set_xlabel("seconds")
        ax.set_ylabel("mae vs converged Tachyon reference (1/255)")
        ax.set_title(scene)
        ax.legend(fontsize=7)
        fig.tight_layout(rect=(0, 0.03, 1, 1))
        C.chart_note(fig, C.machine_line())
        fig.savefig(out / f"accuracy_{scene}.png", dpi=110)
        plt.close(fig)
