"""Per-scene timings: tachyon-nox (2 threads) and our whole process, our ``render_s``,
their ratios, and the conformance error (:func:`tachyon2mi.conformance.compare`).

Our process runs once untimed first, so the timed runs find their kernels in Dr.Jit's
on-disk cache (a warm cache); Tachyon has nothing to warm.  The status uses the
conformance bounds; antialiased scenes are compared without Tachyon's noise floor
(``python -m tachyon2mi.conformance`` measures it), so they show "noisy (AA)" when
they miss the strict bound."""
from __future__ import annotations

from pathlib import Path
from typing import List, Optional

from . import common as C

COLS = [("scene", "scene", "{}"), ("res", "res", "{}"), ("AA", "aa", "{}"),
        ("Tachyon s", "tachyon_s", "{:.3f}"), ("ours s", "ours_s", "{:.2f}"),
        ("ours render_s", "render_s", "{:.3f}"), ("process ratio", "process_ratio", "{:.1f}"),
        ("render_s / Tachyon", "render_ratio", "{:.1f}"), ("mae /255", "mae", "{:.3f}"),
        ("fg mae /255", "fg_mae", "{:.3f}"), ("within ≤2", "within", "{:.3f}"),
        ("status", "status", "{}")]


def run(scenes: List[Path], repeat: int, res: Optional[tuple], out: Optional[Path],
        timeout: float = 600, warm: bool = True) -> List[dict]:
    rows = []
    extra = ["-res", str(res[0]), str(res[1])] if res else []
    for path in scenes:
        w = C.Work(path)
        row = {"scene": path.stem, "aa": w.facts.antialiasing}
        try:
            refs = [w.tachyon(extra, timeout) for _ in range(repeat)]
            if warm:                  # untimed: puts this scene's kernels into Dr.Jit's disk cache
                w.ours(extra, timeout)
            ours = [w.ours(extra, timeout) for _ in range(repeat)]
            ref, our = refs[-1], ours[-1]
            if ref.image is not None:
                row["res"] = f"{ref.image.shape[1]}x{ref.image.shape[0]}"
            row["tachyon_s"] = C.median([r.wall_s for r in refs]) if not ref.error else None
            row["ours_s"] = C.median([r.wall_s for r in ours]) if not our.error else None
            row["render_s"] = C.median([r.stats.get("render_s") for r in ours])
            row["process_ratio"] = C.ratio(row["ours_s"], row["tachyon_s"])
            row["render_ratio"] = C.ratio(row["render_s"], row["tachyon_s"])
            m = w.compare(ref, our)
            if m:
                row.update(mae=m["mae"], fg_mae=m["fg_mae"], within=m["within"], max_err=m["max_err"])
                aa = w.facts.antialiasing > 0
                ok, why = C.conf.bounds_ok(m, aa, None)
                # antialiased scenes: the strict bound without Tachyon's noise floor
                row["status"] = "pass" if ok else ("noisy (AA)" if aa else "fail")
                row["reasons"] = why
            else:
                row["status"] = ("reference-error: " + ref.error[:60]) if ref.error else \
                    ("error: " + (our.error or "?")[:80])
        finally:
            w.close()
        print("  " + "  ".join(f"{h}={C.fmt(row.get(k), f)}" for h, k, f in COLS), flush=True)
        rows.append(row)
    C.write_table(rows, out, "scenes")
    _chart(rows, out)
    return rows


def _chart(rows, out):
    plt = C.pyplot() if out else None
    if plt is None:
        return
    rs = [r for r in rows if r.get("process_ratio")]
    if not rs:
        return
    fig, ax = plt.subplots(figsize=(max(6, 0.35 * len(rs)), 4))
    x = range(len(rs))
    ax.bar([i - 0.2 for i in x], [r["process_ratio"] for r in rs], 0.4, label="whole process / Tachyon")
    ax.bar([i + 0.2 for i in x], [r["render_ratio"] or 0 for r in rs], 0.4, label="render_s / Tachyon")
    ax.set_yscale("log")
    ax.axhline(1.0, color="k", lw=0.5)
    ax.set_xticks(list(x))
    ax.set_xticklabels([r["scene"] for r in rs], rotation=70, fontsize=7)
    ax.set_ylabel("time ratio (ours / tachyon-nox, 2 threads)")
    ax.legend()
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    C.chart_note(fig, C.machine_line())
    fig.savefig(out / "scenes.png", dpi=110)
    plt.close(fig)
