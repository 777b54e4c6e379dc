"""Tachyon's scene-changing command-line flags, applied to a parsed scene (spec §1).

Tachyon applies these after parsing, so they win over the file (spec §3.3: "the
command-line options are applied after parsing and override these settings").
:class:`Overrides` holds what was given (``None``: not given); :func:`apply` returns a new
:class:`~tachyon2mi.model.Scene` made with ``dataclasses.replace``; the input is untouched.

Order of application where two flags touch the same value (Tachyon's own order is not
observable from the usage text; this one makes every combination meaningful):
``-rescale_lights`` then ``-auto_skylight`` (which *sets* the light scale) then
``-add_skylight`` (which only turns AO on); the ``-trans_*`` flags act in the order given.

``-camfile`` is not a scene change but a sequence of cameras: :func:`read_camfile` and
:func:`camera_sequence`.
"""
from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from typing import List, Optional, Tuple

from .errors import SceneError, SourceLoc
from .model import AmbientOcclusion, Camera, Scene

# Flag word -> model value, for the flags that pick one of a few values.
SHADER_FLAGS = {
    "-fullshade": "full", "-mediumshade": "medium",
    "-lowshade": "low", "-lowestshade": "lowest",
}
HIGHLIGHT_FLAGS = {
    "-shade_phong": "phong", "-shade_blinn": "blinn",
    "-shade_blinn_fast": "blinn_fast", "-shade_nullphong": "null",
}
TRANS_FLAGS = {"-trans_orig": "orig", "-trans_raster3d": "raster3d", "-trans_vmd": "vmd"}
SHADOW_FILTER_FLAGS = {"-shadow_filter_on": True, "-shadow_filter_off": False}
# -fog_radial is the usage text's name; the code accepts -fog_normal (spec §1).  Both work.
FOG_FLAGS = {"-fog_normal": False, "-fog_radial": False, "-fog_vmd": True}
NORMAL_FIXUPS = ("off", "flip", "guess")
DEFAULT_SKYLIGHT_SAMPLES = 128


@dataclass(frozen=True)
class Overrides:
    """Command-line scene changes; ``None`` (or empty) means "as in the file"."""
    res: Optional[Tuple[int, int]] = None          # -res X Y
    aasamples: Optional[int] = None                # -aasamples n
    raydepth: Optional[int] = None                 # -raydepth n
    shader_mode: Optional[str] = None              # -fullshade ... -lowestshade
    rescale_lights: Optional[float] = None         # -rescale_lights f (used only if f < 1)
    auto_skylight: Optional[float] = None          # -auto_skylight f
    add_skylight: Optional[float] = None           # -add_skylight f
    skylight_samples: Optional[int] = None         # -skylight_samples n (default 128)
    highlight: Optional[str] = None                # -shade_phong ... -shade_nullphong
    trans: Tuple[str, ...] = ()                    # -trans_orig/-trans_raster3d/-trans_vmd, in order
    trans_max_surfaces: Optional[int] = None       # -trans_max_surfaces n
    shadow_filter: Optional[bool] = None           # -shadow_filter_on / -shadow_filter_off
    fog_vmd: Optional[bool] = None                 # -fog_vmd / -fog_normal (-fog_radial)
    normal_fixup: Optional[str] = None             # -normalfixup off|flip|guess
    camfile: Optional[str] = None                  # -camfile f

    def __post_init__(self):
        # Values reach here from the CLI (already checked) or from Python callers.
        if self.res is not None and (len(self.res) != 2 or min(self.res) < 1):
            raise ValueError(f"res must be two positive integers, got {self.res!r}")
        for name in ("aasamples", "raydepth", "trans_max_surfaces"):
            v = getattr(self, name)
            if v is not None and v < 0:
                raise ValueError(f"{name} must be >= 0, got {v}")
        if self.skylight_samples is not None and self.skylight_samples < 1:
            raise ValueError(f"skylight_samples must be >= 1, got {self.skylight_samples}")
        checks = (("shader_mode", SHADER_FLAGS.values()), ("highlight", HIGHLIGHT_FLAGS.values()),
                  ("normal_fixup", NORMAL_FIXUPS))
        for name, allowed in checks:
            v = getattr(self, name)
            if v is not None and v not in tuple(allowed):
                raise ValueError(f"{name} must be one of {', '.join(allowed)}, got {v!r}")
        for t in self.trans:
            if t not in TRANS_FLAGS.values():
                raise ValueError(f"trans entries must be orig, raster3d or vmd, got {t!r}")

    @property
    def empty(self) -> bool:
        return self == Overrides()


def _camera(cam: Camera, ov: Overrides) -> Camera:
    changes = {}
    if ov.aasamples is not None:
        changes["antialiasing"] = ov.aasamples
    if ov.raydepth is not None:
        changes["raydepth"] = ov.raydepth
    return dataclasses.replace(cam, **changes) if changes else cam


def _settings(s, ov: Overrides):
    changes = {}
    if ov.shader_mode is not None:
        changes["shader_mode"] = ov.shader_mode
    if ov.highlight is not None:
        changes["highlight"] = ov.highlight
    vmd, r3d = s.trans_vmd, s.trans_raster3d
    for t in ov.trans:              # orig resets; the others OR in a flag (spec §1, §6.5)
        if t == "orig":
            vmd = r3d = False
        elif t == "vmd":
            vmd = True
        else:
            r3d = True
    if ov.trans:
        changes.update(trans_vmd=vmd, trans_raster3d=r3d)
    if ov.trans_max_surfaces is not None:
        changes["trans_max_surfaces"] = ov.trans_max_surfaces
    if ov.shadow_filter is not None:
        changes["shadow_filter"] = ov.shadow_filter
    if ov.fog_vmd is not None:
        changes["fog_vmd"] = ov.fog_vmd
    if ov.normal_fixup is not None:
        changes["normal_fixup"] = ov.normal_fixup

    scale, ao = s.light_scale, s.ao
    samples = ov.skylight_samples or DEFAULT_SKYLIGHT_SAMPLES
    if ov.rescale_lights is not None and ov.rescale_lights < 1:    # only if f < 1 (spec §1)
        scale = ov.rescale_lights
    if ov.auto_skylight is not None:
        f = ov.auto_skylight
        scale = max(0.0, 1.0 - f)
        ao = AmbientOcclusion(color=(f, f, f), samples=samples, rescale_direct=scale)
    if ov.add_skylight is not None:
        f = ov.add_skylight
        ao = AmbientOcclusion(color=(f, f, f), samples=samples,
                              rescale_direct=ao.rescale_direct if ov.auto_skylight is not None else None)
    elif ov.skylight_samples is not None and ao is not None and ov.auto_skylight is None:
        # -skylight_samples alone changes the sample count of the file's AO.
        ao = dataclasses.replace(ao, samples=samples)
    if scale != s.light_scale:
        changes["light_scale"] = scale
    if ao is not s.ao:
        changes["ao"] = ao
    return dataclasses.replace(s, **changes) if changes else s


def apply(scene: Scene, ov: Overrides) -> Scene:
    """The scene with the command-line flags of ``ov`` applied (spec §1)."""
    if ov.empty:
        return scene
    changes = {}
    cam = _camera(scene.camera, ov)
    if cam is not scene.camera:
        changes["camera"] = cam
    st = _settings(scene.settings, ov)
    if st is not scene.settings:
        changes["settings"] = st
    if ov.res is not None:
        # -res changes the image-plane aspect and therefore the horizontal FOV (spec §1).
        changes["resolution"] = (int(ov.res[0]), int(ov.res[1]))
        changes["loc"] = None      # the size no longer comes from the RESOLUTION statement
    return dataclasses.replace(scene, **changes) if changes else scene


# --------------------------------------------------------------------------- -camfile


Frame = Tuple[Tuple[float, float, float], Tuple[float, float, float], Tuple[float, float, float]]


def read_camfile(path) -> List[Frame]:
    """The frames of a Tachyon camera file: per line 9 floats, viewdir(3) updir(3) center(3).

    Blank lines and ``#`` comment lines are skipped.  Raises :class:`SceneError` with the
    line of a malformed entry, or for a file without frames.
    """
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            lines = fh.read().splitlines()
    except OSError as e:
        raise SceneError(f"cannot open camera file: {e.strerror or e}", file=path) from None
    frames: List[Frame] = []
    for no, line in enumerate(lines, 1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        words = text.split()
        loc = SourceLoc(path, no, 1, line)
        if len(words) != 9:
            raise SceneError(f"a camera line needs 9 numbers (viewdir updir center), found {len(words)}",
                             loc)
        try:
            v = [float(w) for w in words]
        except ValueError:
            bad = next(w for w in words if not _is_float(w))
            raise SceneError(f"expected a number, found {bad!r}", loc) from None
        frames.append((tuple(v[0:3]), tuple(v[3:6]), tuple(v[6:9])))
    if not frames:
        raise SceneError("camera file has no frames (9 numbers per line)", file=path)
    return frames


def _is_float(w: str) -> bool:
    try:
        float(w)
        return True
    except ValueError:
        return False


def camera_sequence(scene: Scene, camfile) -> List[Camera]:
    """One camera per camfile frame: the scene's camera moved to each viewdir/updir/center."""
    return [dataclasses.replace(scene.camera, viewdir=vd, updir=up, center=c)
            for vd, up, c in read_camfile(camfile)]


def frames(scene: Scene, ov: Overrides) -> List[Scene]:
    """The scenes to render: ``[apply(scene, ov)]``, or one per camera of ``ov.camfile``."""
    base = apply(scene, ov)
    if ov.camfile is None:
        return [base]
    return [dataclasses.replace(base, camera=c) for c in camera_sequence(base, ov.camfile)]
