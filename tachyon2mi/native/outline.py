"""OUTLINE / OUTLINE_WIDTH (VMD's edge darkening, spec §6.4) for the native scene.

Tachyon multiplies the diffuse term of a hit by

    o = (1 − OUTLINE) + edge · OUTLINE,  edge = 1 − q^((1 − OUTLINE_WIDTH)·32),  q = 1 − (N·d)²,

d being the direction of the ray that found the hit: surfaces seen edge-on (N·d → 0) get
(1 − OUTLINE) of their diffuse light, surfaces seen face-on all of it. In a BSDF that
direction is ``si.wi`` (in the local frame, N·d = −wi.z), so the registered
``tachyon_look`` applies ``o`` to its diffuse lobe exactly, for camera and bounce rays
alike (as Tachyon applies it to every ray's hit). The factor depends on the direction the
light leaves the surface, not on where it comes from, so it is not reciprocal: it is
meant for paths traced from the camera (``path``, ``volpath``, ``prb``, ``direct``).

The physical look has no built-in BSDF whose diffuse albedo depends on the viewing
angle, so it draws no outline (a warning names ``materials="tachyon"``).
"""
from __future__ import annotations


def factor(cos_view, outline, width):
    """o of spec §6.4 for |N·d| = ``cos_view`` (numpy or Dr.Jit arrays, or floats)."""
    q = 1.0 - cos_view * cos_view
    q = q * (q > 0)                       # clamp at 0 without a branch (works for both)
    edge = 1.0 - q ** ((1.0 - width) * 32.0)
    return (1.0 - outline) + edge * outline


def drjit_factor(cos_view, outline: float, width: float):
    """:func:`factor` for Dr.Jit Floats inside a BSDF (1 where OUTLINE is 0)."""
    import drjit as dr
    if outline <= 0:
        return 1.0
    q = dr.maximum(1.0 - cos_view * cos_view, 0.0)
    edge = 1.0 - dr.power(q, (1.0 - width) * 32.0)
    return (1.0 - outline) + edge * outline
