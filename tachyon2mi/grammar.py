"""The keyword tables of the Tachyon 0.99b6 scene language (spec §3).

Kept apart from the parser so that the grammar can be read in one place: the statement
keywords and which handler reads each (:data:`STATEMENTS`), the fixed field layout of the
bulk primitives, and the texture-function parameter lists.
"""
from __future__ import annotations

from typing import Dict, Tuple

# Declarations that may start a statement (spec §3.1), used for "did you mean".
DECLARATIONS = (
    "CAMERA", "SHADER_MODE", "LIGHT", "DIRECTIONAL_LIGHT", "SPOTLIGHT", "SKY_LIGHT",
    "BACKGROUND", "BACKGROUND_GRADIENT", "FOG", "TEXDEF", "TEXALIAS", "IMAGEDEF",
    "SPHERE", "TRI", "STRI", "VCSTRI", "VERTEXARRAY", "PLANE", "RING", "CYLINDER",
    "FCYLINDER", "POLYCYLINDER", "BOX", "SCALARVOL", "SCAPE", "TPOLYFILE", "MGFFILE",
    "INCLUDE", "START_CLIPGROUP", "END_CLIPGROUP", "#", "END_SCENE",
)

# Words that end a texture body's context: used to recognise the old TEXFUNC syntax
# without image name / CENTER (spec §0, TBB dialect; texture.dat).
TEXTURE_FOLLOWERS = frozenset(DECLARATIONS) | {
    "END_VERTEXARRAY", "TRIMESH", "TRISTRIP", "COLORS", "TEXTURE", "BEGIN_SCENE"}


class Layout:
    """A bulk primitive: keyword/count fields, then a texture reference.

    ``offsets`` are the positions of the number tokens relative to the statement keyword,
    ``after`` the keyword each number follows (for error messages).
    """

    def __init__(self, kind: str, fields: Tuple[Tuple[str, int], ...]):
        self.kind = kind
        self.fields = fields
        offs, after, kws = [], [], []
        pos = 1
        for kw, cnt in fields:
            kws.append(pos)
            pos += 1
            for _ in range(cnt):
                offs.append(pos)
                after.append(kw)
                pos += 1
        self.keyword_offsets = tuple(kws)
        self.offsets = tuple(offs)
        self.after = tuple(after)
        self.width = len(offs)
        self.texture_offset = pos         # token after the last number


_V = 3
BULK: Dict[str, Layout] = {
    "SPHERE": Layout("sphere", (("CENTER", _V), ("RAD", 1))),
    "FCYLINDER": Layout("fcylinder", (("BASE", _V), ("APEX", _V), ("RAD", 1))),
    "CYLINDER": Layout("cylinder", (("CENTER", _V), ("AXIS", _V), ("RAD", 1))),
    "PLANE": Layout("plane", (("CENTER", _V), ("NORMAL", _V))),
    "RING": Layout("ring", (("CENTER", _V), ("NORMAL", _V), ("INNER", 1), ("OUTER", 1))),
    "BOX": Layout("box", (("MIN", _V), ("MAX", _V))),
    "TRI": Layout("tri", (("V0", _V), ("V1", _V), ("V2", _V))),
    "STRI": Layout("stri", (("V0", _V), ("V1", _V), ("V2", _V),
                            ("N0", _V), ("N1", _V), ("N2", _V))),
    "VCSTRI": Layout("vcstri", (("V0", _V), ("V1", _V), ("V2", _V),
                                ("N0", _V), ("N1", _V), ("N2", _V),
                                ("C0", _V), ("C1", _V), ("C2", _V))),
}

# Statement keyword -> (handler group, method) of tachyon2mi/readers; the parser builds its
# dispatch table from this.  Groups: "file" (the parser itself: INCLUDE, MGFFILE),
# "settings", "lights", "textures", "objects", "volumes".
STATEMENTS: Dict[str, Tuple[str, str]] = {
    "CAMERA": ("settings", "st_camera"), "SHADER_MODE": ("settings", "st_shader_mode"),
    "BACKGROUND": ("settings", "st_background"),
    "BACKGROUND_GRADIENT": ("settings", "st_background_gradient"), "FOG": ("settings", "st_fog"),
    "LIGHT": ("lights", "st_light"), "SPOTLIGHT": ("lights", "st_spotlight"),
    "DIRECTIONAL_LIGHT": ("lights", "st_directional_light"),
    "SKY_LIGHT": ("lights", "st_sky_light"),
    "TEXDEF": ("textures", "st_texdef"), "TEXALIAS": ("textures", "st_texalias"),
    "IMAGEDEF": ("textures", "st_imagedef"),
    "POLYCYLINDER": ("objects", "st_polycylinder"), "TPOLYFILE": ("objects", "st_tpolyfile"),
    "VERTEXARRAY": ("objects", "st_vertexarray"),
    "START_CLIPGROUP": ("objects", "st_clipgroup"),
    "END_CLIPGROUP": ("objects", "st_end_clipgroup"),
    **dict.fromkeys(BULK, ("objects", "st_bulk")),
    "SCALARVOL": ("volumes", "st_scalarvol"), "SCAPE": ("volumes", "st_scape"),
    "INCLUDE": ("file", "st_include"), "MGFFILE": ("file", "st_mgffile"),
}

# Bulk kinds read in column-wise runs first (tachyon2mi/readers/runs.py); VCSTRI's inline
# body differs per triangle in practice, so it is always read one at a time.
RUNS = tuple(k for k in BULK if k != "VCSTRI")

# TEXFUNC n -> (takes an image name, vector fields after it) (spec §3.6).  Any other n
# (0, 11, -1, ...) takes no parameters.
_CRS = ("CENTER", "ROTATE", "SCALE")
TEXFUNC_PARAMS: Dict[int, Tuple[bool, Tuple[str, ...]]] = {
    1: (False, _CRS), 2: (False, _CRS), 3: (False, _CRS),
    4: (False, _CRS), 5: (False, _CRS), 6: (False, _CRS),
    7: (True, _CRS), 8: (True, _CRS),
    9: (True, _CRS + ("UAXIS", "VAXIS")),
    10: (True, _CRS + ("UAXIS", "VAXIS", "WAXIS")),
}

SHADER_MODES = {"FULL": "full", "MEDIUM": "medium", "LOW": "low", "LOWEST": "lowest",
                "AUTO": "full"}
PROJECTIONS = {"PERSPECTIVE": "perspective", "ORTHOGRAPHIC": "orthographic",
               "FISHEYE": "fisheye", "PERSPECTIVE_DOF": "perspective_dof"}
FOG_MODES = {"LINEAR": "linear", "EXP": "exp", "EXP2": "exp2", "OFF": "off"}
GRADIENTS = {"SKY_SPHERE": "sky_sphere", "SKY_ORTHO_PLANE": "sky_ortho_plane"}
UNSUPPORTED_SUFFIXES = {".nff": "NFF", ".ac": "AC3D"}
