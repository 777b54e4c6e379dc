"""The scene model: what a Tachyon file says, independent of any renderer.

Small things are frozen dataclasses that keep their source location (``loc``);
bulk geometry is a handful of numpy arrays per primitive kind, so a million
spheres are five arrays, not a million objects.  Everything is float64 holding
float32-rounded values (Tachyon reads every number with ``%f`` into a float,
spec §2), so the model is exact and the compiler decides where to re-centre.

Texture references are indices into ``Scene.textures``.  Index 0 is always the
default texture Tachyon uses for unknown names (Ka 0.1, Kd 0.9, white; spec §3.6).
Clip-group references are indices into ``Scene.clip_groups`` (-1: not clipped).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Optional, Tuple

import numpy as np

Vec3 = Tuple[float, float, float]

# --------------------------------------------------------------------------- camera


@dataclass(frozen=True)
class Camera:
    """CAMERA block (spec §3.2, §5). ``frustum`` is (left, right, bottom, top) or None."""
    projection: str = "perspective"      # perspective | orthographic | fisheye | perspective_dof
    zoom: float = 1.0
    aspect: float = 1.0
    antialiasing: int = 0
    raydepth: int = 6
    center: Vec3 = (0.0, 0.0, 0.0)
    viewdir: Vec3 = (0.0, 0.0, 1.0)
    updir: Vec3 = (0.0, 1.0, 0.0)
    frustum: Optional[Tuple[float, float, float, float]] = None
    focal_length: float = 1.0            # parsed but ignored by Tachyon 0.99b6: the focal distance is 1 (§3.2)
    aperture: float = 0.0
    loc: object = None


# --------------------------------------------------------------------------- lights


@dataclass(frozen=True)
class Attenuation:
    constant: float
    linear: float
    quadratic: float


@dataclass(frozen=True)
class PointLight:
    """LIGHT or SPOTLIGHT (spec §3.4, §6.2). A spotlight has ``spot_direction`` set;
    fall-off angles are in degrees as written."""
    center: Vec3
    rad: float
    color: Vec3
    attenuation: Optional[Attenuation] = None
    spot_direction: Optional[Vec3] = None
    falloff_start: float = 0.0
    falloff_end: float = 0.0
    loc: object = None

    @property
    def is_spot(self) -> bool:
        return self.spot_direction is not None


@dataclass(frozen=True)
class DirectionalLight:
    """DIRECTIONAL_LIGHT: ``direction`` is the way the light travels (spec §3.4)."""
    direction: Vec3
    color: Vec3
    loc: object = None


# --------------------------------------------------------------------------- textures


@dataclass(frozen=True)
class Texture:
    """A texture body (spec §3.6) or the default texture.

    ``texfunc`` 0..10; ``image`` is the file name or IMAGEDEF name for 7..10 as written,
    ``image_path`` the resolved file (None for IMAGEDEF names or missing files).
    ``name`` is the TEXDEF name, or None for inline bodies.
    """
    ambient: float = 0.1
    diffuse: float = 0.9
    specular: float = 0.0
    opacity: float = 1.0
    transmode_r3d: bool = False
    outline: float = 0.0
    outline_width: float = 0.0
    phong: float = 0.0
    phong_type: str = "plastic"          # plastic | metal
    phong_size: float = 100.0
    color: Vec3 = (1.0, 1.0, 1.0)
    texfunc: int = 0
    image: Optional[str] = None
    image_path: Optional[str] = None
    center: Vec3 = (0.0, 0.0, 0.0)
    rotate: Vec3 = (0.0, 0.0, 0.0)
    scale: Vec3 = (1.0, 1.0, 1.0)
    uaxis: Vec3 = (1.0, 0.0, 0.0)
    vaxis: Vec3 = (0.0, 1.0, 0.0)
    waxis: Vec3 = (0.0, 0.0, 1.0)
    name: Optional[str] = None
    loc: object = None

    @property
    def is_default(self) -> bool:
        return self.loc is None and self.name is None


DEFAULT_TEXTURE = Texture()


@dataclass(frozen=True)
class ImageDef:
    """IMAGEDEF: ``data`` is uint8 (z, y, x, 3), x fastest in the file."""
    name: str
    resolution: Tuple[int, int, int]
    data: np.ndarray
    loc: object = None


# --------------------------------------------------------------------------- settings


@dataclass(frozen=True)
class AmbientOcclusion:
    color: Vec3
    samples: int
    rescale_direct: Optional[float] = None   # None: the light scale is left alone (SKY_LIGHT)


@dataclass(frozen=True)
class Fog:
    """FOG (spec §3.5, §6.7). mode: linear | exp | exp2 | off."""
    mode: str = "off"
    start: float = 0.0
    end: float = 1.0
    density: float = 1.0
    color: Vec3 = (0.0, 0.0, 0.0)
    loc: object = None


@dataclass(frozen=True)
class BackgroundGradient:
    """BACKGROUND_GRADIENT (spec §6.8). kind: sky_sphere | sky_ortho_plane."""
    kind: str
    updir: Vec3
    topval: float
    bottomval: float
    topcolor: Vec3
    bottomcolor: Vec3
    loc: object = None


@dataclass(frozen=True)
class Settings:
    """Scene-wide shading state (SHADER_MODE, BACKGROUND, FOG, ... ; spec §3.3, §4)."""
    shader_mode: str = "full"            # full | medium | low | lowest  ("auto" becomes full)
    trans_vmd: bool = False
    trans_raster3d: bool = False
    trans_max_surfaces: Optional[int] = None    # None: unlimited
    shadow_filter: bool = True
    fog_vmd: bool = False                # planar fog
    ao: Optional[AmbientOcclusion] = None
    light_scale: float = 1.0             # RESCALE_DIRECT
    background: Vec3 = (0.0, 0.0, 0.0)
    gradient: Optional[BackgroundGradient] = None
    fog: Fog = Fog()
    normal_fixup: str = "off"            # off | flip | guess (command line only, §7.3)
    highlight: str = "blinn"             # blinn | phong | blinn_fast | null (command line only, §6.3)


# --------------------------------------------------------------------------- bulk geometry


def _empty(*shape, dtype=np.float64):
    return np.zeros((0,) + shape, dtype=dtype)


@dataclass(frozen=True)
class LocArray:
    """Locations of the primitives of one kind: per primitive a source index (into
    ``Scene.sources``) and a token index in that source."""
    source: np.ndarray = field(default_factory=lambda: _empty(dtype=np.int32))
    token: np.ndarray = field(default_factory=lambda: _empty(dtype=np.int64))

    def __len__(self) -> int:
        return len(self.token)


@dataclass(frozen=True)
class Spheres:
    center: np.ndarray = field(default_factory=lambda: _empty(3))       # (N,3)
    radius: np.ndarray = field(default_factory=lambda: _empty())         # (N,)
    texture: np.ndarray = field(default_factory=lambda: _empty(dtype=np.int32))
    clip: np.ndarray = field(default_factory=lambda: _empty(dtype=np.int32))
    loc: LocArray = field(default_factory=LocArray)

    @functools.cached_property
    def bounds(self):
        """(min, max) corners of the spheres, computed once (the native compiler asks three
        times; 10⁶ spheres take ~0.1 s each)."""
        r = self.radius[:, None]
        return (self.center - r).min(0), (self.center + r).max(0)

    def __len__(self) -> int:
        return len(self.radius)


@dataclass(frozen=True)
class Cylinders:
    """FCYLINDER (and POLYCYLINDER segments): capless shells from base to apex."""
    base: np.ndarray = field(default_factory=lambda: _empty(3))
    apex: np.ndarray = field(default_factory=lambda: _empty(3))
    radius: np.ndarray = field(default_factory=lambda: _empty())
    texture: np.ndarray = field(default_factory=lambda: _empty(dtype=np.int32))
    clip: np.ndarray = field(default_factory=lambda: _empty(dtype=np.int32))
    loc: LocArray = field(default_factory=LocArray)

    def __len__(self) -> int:
        return len(self.radius)


@dataclass(frozen=True)
class InfiniteCylinders:
    """CYLINDER: infinite along ``axis`` through ``center`` (axis length irrelevant)."""
    center: np.ndarray = field(default_factory=lambda: _empty(3))
    axis: np.ndarray = field(default_factory=lambda: _empty(3))
    radius: np.ndarray = field(default_factory=lambda: _empty())
    texture: np.ndarray = field(default_factory=lambda: _empty(dtype=np.int32))
    clip: np.ndarray = field(default_factory=lambda: _empty(dtype=np.int32))
    loc: LocArray = field(default_factory=LocArray)

    def __len__(self) -> int:
        return len(self.radius)


@dataclass(frozen=True)
class Planes:
    center: np.ndarray = field(default_factory=lambda: _empty(3))
    normal: np.ndarray = field(default_factory=lambda: _empty(3))
    texture: np.ndarray = field(default_factory=lambda: _empty(dtype=np.int32))
    clip: np.ndarray = field(default_factory=lambda: _empty(dtype=np.int32))
    loc: LocArray = field(default_factory=LocArray)

    def __len__(self) -> int:
        return len(self.texture)


@dataclass(frozen=True)
class Rings:
    center: np.ndarray = field(default_factory=lambda: _empty(3))
    normal: np.ndarray = field(default_factory=lambda: _empty(3))
    inner: np.ndarray = field(default_factory=lambda: _empty())
    outer: np.ndarray = field(default_factory=lambda: _empty())
    texture: np.ndarray = field(default_factory=lambda: _empty(dtype=np.int32))
    clip: np.ndarray = field(default_factory=lambda: _empty(dtype=np.int32))
    loc: LocArray = field(default_factory=LocArray)

    def __len__(self) -> int:
        return len(self.texture)


@dataclass(frozen=True)
class Boxes:
    min: np.ndarray = field(default_factory=lambda: _empty(3))
    max: np.ndarray = field(default_factory=lambda: _empty(3))
    texture: np.ndarray = field(default_factory=lambda: _empty(dtype=np.int32))
    clip: np.ndarray = field(default_factory=lambda: _empty(dtype=np.int32))
    loc: LocArray = field(default_factory=LocArray)

    def __len__(self) -> int:
        return len(self.texture)


# Triangle kinds: TRI (flat normal), STRI (vertex normals), VCSTRI (vertex normals and colours).
TRI, STRI, VCSTRI = 0, 1, 2
TRIANGLE_KIND_NAMES = {TRI: "tri", STRI: "stri", VCSTRI: "vcstri"}


@dataclass(frozen=True)
class Triangles:
    """Every triangle of the scene: TRI, STRI, VCSTRI, VERTEXARRAY faces, TPOLYFILE faces.

    ``vertices`` (N,3,3) = V0, V1, V2; ``normals`` (N,3,3) vertex normals (zeros for TRI);
    ``colors`` (N,3,3) per-vertex colours (zeros unless VCSTRI); ``kind`` (N,) uint8.
    Vertex order and normals are exactly as written: the winding rule (§7.3) is the
    compiler's business.
    """
    vertices: np.ndarray = field(default_factory=lambda: _empty(3, 3))
    normals: np.ndarray = field(default_factory=lambda: _empty(3, 3))
    colors: np.ndarray = field(default_factory=lambda: _empty(3, 3))
    kind: np.ndarray = field(default_factory=lambda: _empty(dtype=np.uint8))
    texture: np.ndarray = field(default_factory=lambda: _empty(dtype=np.int32))
    clip: np.ndarray = field(default_factory=lambda: _empty(dtype=np.int32))
    loc: LocArray = field(default_factory=LocArray)

    def __len__(self) -> int:
        return len(self.kind)


@dataclass(frozen=True)
class Scape:
    """SCAPE (spec §9.1): generated into a mesh by the compiler."""
    res: Tuple[int, int]
    scale: Tuple[float, float]
    center: Vec3
    texture: int
    clip: int = -1
    loc: object = None

    @property
    def triangle_count(self) -> int:
        m, n = self.res
        return 2 * max(m - 1, 0) * max(n - 1, 0)


@dataclass(frozen=True)
class ScalarVol:
    """SCALARVOL (spec §9.2). ``path`` is the resolved file or None when missing."""
    min: Vec3
    max: Vec3
    dim: Tuple[int, int, int]
    file: str
    path: Optional[str]
    texture: int
    clip: int = -1
    loc: object = None


@dataclass(frozen=True)
class ClipGroup:
    """START_CLIPGROUP planes (k,4): a hit p is discarded if a·p > d for any plane (§3.8)."""
    planes: np.ndarray
    loc: object = None


@dataclass(frozen=True)
class Geometry:
    spheres: Spheres = field(default_factory=Spheres)
    cylinders: Cylinders = field(default_factory=Cylinders)
    infinite_cylinders: InfiniteCylinders = field(default_factory=InfiniteCylinders)
    planes: Planes = field(default_factory=Planes)
    rings: Rings = field(default_factory=Rings)
    boxes: Boxes = field(default_factory=Boxes)
    triangles: Triangles = field(default_factory=Triangles)
    scapes: Tuple[Scape, ...] = ()
    volumes: Tuple[ScalarVol, ...] = ()


# --------------------------------------------------------------------------- the scene


@dataclass(frozen=True)
class Scene:
    """A parsed Tachyon scene.

    ``sources`` lists the files read (main file first, then INCLUDEs) so that
    ``LocArray`` entries can be resolved with :meth:`location`.
    """
    path: str
    resolution: Tuple[int, int]
    camera: Camera
    lights: Tuple[object, ...]
    textures: Tuple[Texture, ...]
    settings: Settings
    geometry: Geometry
    images: Tuple[ImageDef, ...] = ()
    clip_groups: Tuple[ClipGroup, ...] = ()
    warnings: Tuple[object, ...] = ()
    sources: Tuple[object, ...] = ()
    features: frozenset = frozenset()    # words such as "fog", "ao", "texfunc7", "legacy_header"
    loc: object = None                   # of RESOLUTION

    def location(self, locs: LocArray, i: int):
        """The SourceLoc of primitive ``i`` of a LocArray."""
        return self.sources[int(locs.source[i])].locate(int(locs.token[i]))

    @property
    def point_lights(self):
        return tuple(l for l in self.lights if isinstance(l, PointLight))

    @property
    def directional_lights(self):
        return tuple(l for l in self.lights if isinstance(l, DirectionalLight))

    def object_count(self) -> int:
        """Tachyon's "Scene contains N objects": point/spot lights plus bounded primitives
        (planes, infinite cylinders and directional lights are not counted)."""
        g = self.geometry
        n = len(self.point_lights) + len(g.spheres) + len(g.cylinders) + len(g.rings)
        n += len(g.boxes) + len(g.triangles) + len(g.volumes)
        n += sum(s.triangle_count for s in g.scapes)
        return n

    def primitive_counts(self) -> dict:
        g = self.geometry
        t = g.triangles
        counts = {
            "sphere": len(g.spheres),
            "fcylinder": len(g.cylinders),
            "cylinder": len(g.infinite_cylinders),
            "plane": len(g.planes),
            "ring": len(g.rings),
            "box": len(g.boxes),
        }
        for k, name in TRIANGLE_KIND_NAMES.items():
            counts[name] = int(np.count_nonzero(t.kind == k))
        counts["scape_triangles"] = sum(s.triangle_count for s in g.scapes)
        counts["scalarvol"] = len(g.volumes)
        return counts

    def bounding_box(self):
        """(min, max) of bounded geometry and point lights, or None if there is none."""
        g = self.geometry
        lo, hi = [], []
        if len(g.spheres):
            a, b = g.spheres.bounds
            lo.append(a); hi.append(b)
        if len(g.cylinders):
            r = g.cylinders.radius[:, None]
            pts = np.concatenate([g.cylinders.base, g.cylinders.apex])
            rr = np.concatenate([r, r])
            lo.append((pts - rr).min(0)); hi.append((pts + rr).max(0))
        if len(g.rings):
            r = g.rings.outer[:, None]
            lo.append((g.rings.center - r).min(0)); hi.append((g.rings.center + r).max(0))
        if len(g.boxes):
            lo.append(np.minimum(g.boxes.min, g.boxes.max).min(0))
            hi.append(np.maximum(g.boxes.min, g.boxes.max).max(0))
        if len(g.triangles):
            v = g.triangles.vertices.reshape(-1, 3)
            lo.append(v.min(0)); hi.append(v.max(0))
        for s in g.scapes:
            m, n = s.res
            c = np.array(s.center)
            half = np.array([s.scale[0] / 2, 0.0, s.scale[1] / 2])
            lo.append(c - half); hi.append(c + half + np.array([0.0, m + n, 0.0]))
        for v in g.volumes:
            lo.append(np.minimum(v.min, v.max)); hi.append(np.maximum(v.min, v.max))
        for l in self.point_lights:
            c = np.array(l.center)
            lo.append(c - l.rad); hi.append(c + l.rad)
        if not lo:
            return None
        return np.min(lo, axis=0), np.max(hi, axis=0)
