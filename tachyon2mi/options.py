"""Options that are not part of the scene: how to render, not what.

Scene-changing command-line flags (``-res``, ``-aasamples``, ``-trans_vmd`` ...) are
applied to the model by :mod:`tachyon2mi.overrides`; everything here is consumed by
the renderer (:mod:`tachyon2mi.render`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional


@dataclass(frozen=True)
class RenderOptions:
    variant: str = "auto"            # auto | llvm_ad_rgb | cuda_ad_rgb | scalar_rgb
    spp: Optional[int] = None        # None: ANTIALIASING + 1 (spec §6.10)
    seed: int = 0
    threads: Optional[int] = None    # -numthreads
    max_memory: Optional[int] = None  # bytes; None: a share of available memory
    progress: str = "auto"           # auto (only on a terminal, renders > 2 s) | on | off
    volume: str = "tachyon"          # tachyon | physical
    exact: Optional[bool] = None     # None: choose; True: the exact ray tree; False: one path per sample
    # ray-tree branches whose accumulated weight is below this are pruned. Measured on a
    # RAYDEPTH 50 cluster of mirror-glass spheres (128²): 0.5/255 → mae 1.03/255 against
    # 0.05/255, 0.05/255 → 0.35/255 against 0.005/255, 0.005/255 → 0.11/255 against
    # 0.0005/255; so this default stays within about 0.5/255 of the full tree there.
    weight_cutoff: float = 0.05 / 255
    # the BVH: auto (built fast, without spatial splits, where the mesh has more than 4
    # triangles per camera sample), high (Mitsuba's default, best to trace) or fast
    bvh: str = "auto"
    # spheres: auto (a grid where the scene's bounded geometry is spheres alone, CPU
    # variants; compile/sphere_grid.py), grid (the same) or proxies (always Embree's)
    spheres: str = "auto"
    # the engine: faithful (Tachyon's look, tachyon2mi.compile) or mitsuba (a scene of
    # Mitsuba's own shapes rendered by a Mitsuba integrator, tachyon2mi.native)
    engine: str = "faithful"
    integrator: Optional[str] = None  # mitsuba engine: any Mitsuba integrator name (default path/volpath)
    materials: str = "physical"      # mitsuba engine: physical | tachyon
    lights: str = "physical"         # mitsuba engine: physical | tachyon
    sensor: str = "builtin"          # mitsuba engine: builtin | tachyon (native/sensors.py)
