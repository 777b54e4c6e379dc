"""Why does a render compile kernels again?  ``python -m tachyon2mi.bench.kernels SCENE [SCENE ...]``

Renders the scenes in order in one process (``--res WxH``, default 256x256; repeat a
name to render it again) and prints, per render, the hash of each JIT kernel it
launched and whether it was compiled or found in Dr.Jit's cache.  Where a render
compiled a kernel, the LLVM IR is diffed against the previous render's kernel at the
same position, so the line that makes the two differ (a literal constant, an
alignment, ...) is shown.
"""
from __future__ import annotations

import argparse
import difflib


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenes", nargs="+")
    ap.add_argument("--res", default="256x256")
    ap.add_argument("--spp", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--lines", type=int, default=8, help="diff lines shown per kernel")
    a = ap.parse_args(argv)
    from ..options import RenderOptions
    from ..overrides import Overrides, apply
    from ..parser import parse
    from ..render import render, select_variant
    select_variant("llvm_ad_rgb")
    import drjit as dr
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    w, h = (int(x) for x in a.res.lower().split("x"))
    prev = None
    for k, path in enumerate(a.scenes):
        sc = apply(parse(path), Overrides(res=(w, h)))
        dr.kernel_history()
        r = render(sc, RenderOptions(spp=a.spp, seed=a.seed, progress="off"))
        hist = [e for e in dr.kernel_history() if "cache_hit" in e]
        tags = ["{}{}".format(e["hash"][:8], "" if e["cache_hit"] else "*") for e in hist]
        print(f"render {k} {path}: render_s {r.stats['render_s']:.3f}; kernels (* = compiled): "
              + " ".join(tags))
        irs = [e["ir"].getvalue() if hasattr(e.get("ir"), "getvalue") else str(e.get("ir", ""))
               for e in hist]
        if prev is not None:
            for j, e in enumerate(hist):
                if e["cache_hit"] or j >= len(prev):
                    continue
                d = [l for l in difflib.unified_diff(prev[j].splitlines(), irs[j].splitlines(),
                                                     lineterm="", n=0)
                     if l[:1] in "+-" and not l.startswith(("+++", "---")) and "define void" not in l]
                print(f"  kernel {j} differs from the previous render's in {len(d)} lines:")
                for line in d[:a.lines]:
                    print("    " + line.strip()[:160])
        prev = irs
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
