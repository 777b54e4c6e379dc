"""Light statements: LIGHT, SPOTLIGHT, DIRECTIONAL_LIGHT, SKY_LIGHT (spec §3.4).

Owns the field order of the light declarations and the lights' attenuation clause.

May not touch: textures, primitives, the statement table; it appends lights (and the
sky light's ambient-occlusion setting) to the shared context only.
"""
from __future__ import annotations

from .. import model
from .context import HandlerGroup


class LightReader(HandlerGroup):
    """Reads one light declaration per call; ``i0`` is the keyword's token index."""

    def _light_color(self, what: str):
        """``COLOR c3`` or ``ATTENUATION CONSTANT f LINEAR f QUADRATIC f COLOR c3``."""
        j = self.cur.i
        w = self.cur.word("COLOR or ATTENUATION").upper()
        att = None
        if w == "ATTENUATION":
            att = model.Attenuation(self.cur.kw_number("CONSTANT"), self.cur.kw_number("LINEAR"),
                                    self.cur.kw_number("QUADRATIC"))
            self.ctx.features.add("attenuation")
            self.cur.expect("COLOR")
        elif w != "COLOR":
            self.cur.error(f"expected COLOR or ATTENUATION in {what}, found {self.cur.found(j)} "
                           f"(Tachyon aborts the render here)", j)
        return self.cur.vec3("COLOR"), att

    def st_light(self, i0: int) -> None:
        self.cur.i += 1
        center = self.cur.kw_vec3("CENTER")
        rad = self.cur.kw_number("RAD")
        color, att = self._light_color("LIGHT")
        self.ctx.lights.append(model.PointLight(center, rad, color, att, loc=self.cur.loc(i0)))

    def st_spotlight(self, i0: int) -> None:
        self.cur.i += 1
        center = self.cur.kw_vec3("CENTER")
        rad = self.cur.kw_number("RAD")
        direction = self.cur.kw_vec3("DIRECTION")
        start = self.cur.kw_number("FALLOFF_START")
        end = self.cur.kw_number("FALLOFF_END")
        color, att = self._light_color("SPOTLIGHT")
        self.ctx.features.add("spotlight")
        self.ctx.lights.append(model.PointLight(center, rad, color, att, direction, start, end,
                                                loc=self.cur.loc(i0)))

    def st_directional_light(self, i0: int) -> None:
        self.cur.i += 1
        direction = self.cur.kw_vec3("DIRECTION")
        j = self.cur.i
        w = self.cur.word("COLOR after DIRECTION").upper()
        if w != "COLOR":
            # Tachyon swallows the token and creates no light (spec §3.4)
            self.cur.warn(f"DIRECTIONAL_LIGHT without COLOR (found {self.cur.found(j)}): no light "
                          f"created and the token skipped, as Tachyon does", j)
            return
        color = self.cur.vec3("COLOR")
        self.ctx.features.add("directional_light")
        self.ctx.lights.append(model.DirectionalLight(direction, color, self.cur.loc(i0)))

    def st_sky_light(self, i0: int) -> None:
        self.cur.i += 1
        self.cur.expect("NUMSAMPLES")
        n = self.cur.integer("NUMSAMPLES")
        color = self.cur.kw_vec3("COLOR")
        self.ctx.settings["ao"] = model.AmbientOcclusion(color, n, None)
        self.ctx.features.add("ao")

