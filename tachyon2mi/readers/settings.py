"""Scene-wide settings: CAMERA, SHADER_MODE, BACKGROUND, BACKGROUND_GRADIENT, FOG (spec §3.2-3.3).

Owns the camera's field order (projections, depth of field, FRUSTUM), the shader-mode
option table and the background and fog clauses.

May not touch: textures, lights, primitives; it replaces the context's camera and fog and
writes keys of ``ctx.settings`` only.
"""
from __future__ import annotations

import numpy as np

from .. import grammar, model
from ..errors import did_you_mean
from .context import HandlerGroup


class SettingsReader(HandlerGroup):
    """Reads one scene-wide declaration per call; ``i0`` is the keyword's token index."""

    def st_camera(self, i0: int) -> None:
        self.cur.i += 1
        prev = self.ctx.camera
        proj, aperture, focal = prev.projection, prev.aperture, 1.0
        if self.cur.peek_upper() == "PROJECTION":
            self.cur.i += 1
            j = self.cur.i
            word = self.cur.word("a projection after PROJECTION").upper()
            if word in grammar.PROJECTIONS:
                proj = grammar.PROJECTIONS[word]
            else:
                self.cur.warn(f"unknown projection '{self.cur.toks[j]}' ignored (Tachyon keeps "
                              f"the previous one, {proj})", j)
            if word == "PERSPECTIVE_DOF":
                j = self.cur.i
                w = self.cur.peek_upper()
                if w == "FOCALDIST":
                    self.cur.i += 1
                    self.ctx.features.add("focaldist")
                    self.cur.warn("FocalDist (VMD) accepted in place of FOCALLENGTH", j)
                else:
                    self.cur.expect("FOCALLENGTH", "after PERSPECTIVE_DOF")
                focal = self.cur.number("FOCALLENGTH")
                aperture = self.cur.kw_number("APERTURE")
        self.cur.expect("ZOOM")
        j = self.cur.i
        zoom = self.cur.number("ZOOM")
        if zoom == 0:          # the image plane would be infinitely wide (division by zero)
            self.cur.error("ZOOM must not be 0", j)
        self.cur.expect("ASPECTRATIO")
        j = self.cur.i
        aspect = self.cur.number("ASPECTRATIO")
        if aspect == 0:
            self.cur.error("ASPECTRATIO must not be 0", j)
        self.cur.expect("ANTIALIASING")
        aa = self.cur.integer("ANTIALIASING")
        self.cur.expect("RAYDEPTH")
        depth = self.cur.integer("RAYDEPTH")
        center = self.cur.kw_vec3("CENTER")
        self.cur.expect("VIEWDIR")
        jv = self.cur.i
        viewdir = self.cur.vec3("VIEWDIR")
        if not any(viewdir):   # reported at its last number: the vector is zero from there
            self.cur.error("VIEWDIR is zero: the camera has no direction", jv + 2)
        self.cur.expect("UPDIR")
        ju = self.cur.i
        updir = self.cur.vec3("UPDIR")
        v = np.asarray(viewdir, np.float64) / np.linalg.norm(viewdir)
        u = np.asarray(updir, np.float64)
        if np.linalg.norm(np.cross(u, v)) < 1e-12 * max(np.linalg.norm(u), 1e-300):
            self.cur.warn("UPDIR is zero or parallel to VIEWDIR: a perpendicular up direction "
                          "is used instead (Tachyon's image would be undefined)", ju)
        frustum = None
        if self.cur.peek_upper() == "FRUSTUM":
            self.cur.i += 1
            frustum = self.cur.vec3("FRUSTUM") + (self.cur.number("FRUSTUM"),)
            self.ctx.features.add("frustum")
        self.cur.expect("END_CAMERA", "(or FRUSTUM) after UPDIR")
        self.ctx.camera = model.Camera(proj, zoom, aspect, aa, depth, center, viewdir, updir,
                                       frustum, focal, aperture, self.cur.loc(i0))

    # statement -> (its table of words, what the word is called, the expected words)
    CHOICES = {
        "SHADER_MODE": (grammar.SHADER_MODES, "a shader mode after SHADER_MODE",
                        "FULL, MEDIUM, LOW, LOWEST or AUTO"),
        "BACKGROUND_GRADIENT": (grammar.GRADIENTS, "SKY_SPHERE or SKY_ORTHO_PLANE",
                                "SKY_SPHERE or SKY_ORTHO_PLANE"),
    }

    def _choice(self, statement: str):
        """The word after ``statement`` looked up in its table of :data:`CHOICES` (a
        one-line error naming the expected words otherwise)."""
        table, what, expected = self.CHOICES[statement]
        self.cur.i += 1
        j = self.cur.i
        w = self.cur.word(what).upper()
        if w not in table:
            self.cur.error(f"expected {expected} after {statement}, found {self.cur.found(j)}", j)
        return table[w]

    def st_shader_mode(self, i0: int) -> None:
        s = self.ctx.settings
        s["shader_mode"] = self._choice("SHADER_MODE")
        while True:
            j = self.cur.i
            w = self.cur.word("END_SHADER_MODE").upper()
            if w == "END_SHADER_MODE":
                return
            opt = self.SHADER_OPTIONS.get(w)
            if opt is None:
                best = did_you_mean(self.cur.toks[j],
                                    list(self.SHADER_OPTIONS) + ["END_SHADER_MODE"])
                self.cur.error(f"expected a shader option or END_SHADER_MODE, "
                               f"found {self.cur.found(j)}",
                               j, f"did you mean '{best}'?" if best else None)
            opt(self, s)

    def _ao(self, s: dict) -> None:
        color = self.cur.kw_vec3("AMBIENT_COLOR")
        rescale = self.cur.kw_number("RESCALE_DIRECT")
        self.cur.expect("SAMPLES")
        n = self.cur.integer("SAMPLES")
        s["ao"] = model.AmbientOcclusion(color, n, rescale)
        s["light_scale"] = rescale
        self.ctx.features.add("ao")

    def _trans_max(self, s: dict) -> None:
        s["trans_max_surfaces"] = self.cur.integer("TRANS_MAX_SURFACES")

    def _flag(name, value):
        def apply(self, s):
            s[name] = value
            if name.startswith("trans_") and value:
                self.ctx.features.add("transparency_mode")
        return apply

    def _trans_orig(self, s: dict) -> None:
        s["trans_vmd"] = False
        s["trans_raster3d"] = False

    SHADER_OPTIONS = {
        "SHADOW_FILTER_ON": _flag("shadow_filter", True),
        "SHADOW_FILTER_OFF": _flag("shadow_filter", False),
        "TRANS_MAX_SURFACES": _trans_max,
        "TRANS_ORIG": _trans_orig,
        "TRANS_RASTER3D": _flag("trans_raster3d", True),
        "TRANS_VMD": _flag("trans_vmd", True),
        "FOG_VMD": _flag("fog_vmd", True),
        "AMBIENT_OCCLUSION": _ao,
    }
    del _flag

    def st_background(self, i0: int) -> None:
        self.cur.i += 1
        self.ctx.settings["background"] = self.cur.vec3("BACKGROUND")

    def st_background_gradient(self, i0: int) -> None:
        g = model.BackgroundGradient(self._choice("BACKGROUND_GRADIENT"), self.cur.kw_vec3("UPDIR"),
                                     self.cur.kw_number("TOPVAL"), self.cur.kw_number("BOTTOMVAL"),
                                     self.cur.kw_vec3("TOPCOLOR"), self.cur.kw_vec3("BOTTOMCOLOR"),
                                     self.cur.loc(i0))
        self.ctx.settings["gradient"] = g
        self.ctx.features.add("gradient")

    def st_fog(self, i0: int) -> None:
        self.cur.i += 1
        j = self.cur.i
        w = self.cur.word("a fog type after FOG").upper()
        mode = grammar.FOG_MODES.get(w)
        if mode is None:
            mode = self.ctx.fog.mode
            self.cur.warn(f"unknown fog type {self.cur.found(j)}: the fog mode stays '{mode}' "
                          f"(as in Tachyon)", j)
        start = self.cur.kw_number("START")
        end = self.cur.kw_number("END")
        density = self.cur.kw_number("DENSITY")
        color = self.cur.kw_vec3("COLOR")
        self.ctx.fog = model.Fog(mode, start, end, density, color, self.cur.loc(i0))

