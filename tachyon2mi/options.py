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
    weight_cutoff: float = 0.5 / 255 # ray-tree branches below this accumulated weight are pruned
