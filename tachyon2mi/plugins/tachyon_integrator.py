"""The ``tachyon`` integrator: Tachyon's Whitted-style shading (spec §6) on Mitsuba.

It traces Tachyon's whole ray tree breadth first: every level is one wavefront of
rays; each hit adds its local colour to its pixel and spawns a mirror and/or a
straight-through child (spec §6.1 ``Reflect``/``Transmit``), so a surface that is both
reflective and transparent is exact, not sampled. 1 spp is deterministic.

This module owns only the Mitsuba face of the engine: the class Mitsuba and the compiler
see, its set-up (which builds the engine's rooms in :mod:`.engine` and hands each the tables
it needs), the entry points ``render``/``render_backward``/``render_forward`` and the
differentiable parameters. What the engine does is in the rooms (see ``engine/__init__``).
"""
from __future__ import annotations

from typing import List

import drjit as dr
import mitsuba as mi
import numpy as np

from . import backend
from .engine.analytic import Analytic
from .engine.backdrop import Backdrop
from .engine.closest_hit import ClosestHit
# (the specs the compiler hands over, importable from here as before)
from .engine.common import InfCylSpec, LightSpec, PlaneSpec, opaque3, opaque_float
from .engine.core_gate import ShadowCoreGate
from .engine.grid_walk import SphereGridWalk, grid_frame
from .engine.level import WavefrontLevel
from .engine.lights import Lights
from .engine.neighbours import Neighbours
from .engine.primitives import Clipping, Primitives
from .engine.scalar_path import ScalarPath
from .engine.shadows import ShadowQuery
from .engine.surface import SurfaceGeometry
from .engine.wavefront import Wavefront
from .tachyon_camera import CameraFrame


class TachyonIntegrator(mi.CppADIntegrator):
    r"""
    .. _integrator-tachyon:

    Tachyon (:monosp:`tachyon`)
    ---------------------------

    Reproduces Tachyon 0.99's renderer: every light at every hit without falloff
    (unless ATTENUATION), transparent shadow filtering, the MINCONTRIB gates, mirror and
    straight-through rays (both where a surface needs both), RAYDEPTH truncation that
    returns the background, SHADER_MODE FULL/MEDIUM/LOW/LOWEST, fog per ray segment and
    gradient backgrounds; primary rays follow Tachyon's camera exactly.

    It is built by :func:`tachyon2mi.compile.compile_scene` (it needs the compiled
    primitive tables), not from a dictionary. ``mi.render(scene, params)`` works and is
    differentiable with respect to the texture table and the light colours (naive AD:
    the ray tree is shallow).

    Spheres are found through the compiler's sphere grid (``compile/sphere_grid.py``: a DDA
    walk, each listed sphere intersected exactly) under the CPU variants, through proxy
    polyhedra in the one Embree mesh otherwise; everything else bounded is in that mesh.

    The rooms (:mod:`tachyon2mi.plugins.engine`), built by :meth:`setup`:

    * ``closest`` (:class:`ClosestHit`), over ``sphere_grid``, the mesh, ``neighbours``
      and ``analytic``; ``geometry`` (:class:`SurfaceGeometry`) turns a hit into normals;
    * ``shadows`` (:class:`ShadowQuery`), with ``core_gate`` (:class:`ShadowCoreGate`);
    * ``lights`` (:class:`Lights`) and ``backdrop`` (:class:`Backdrop`: background, fog);
    * ``level`` (:class:`WavefrontLevel`): one level of the ray tree, shaded;
    * ``wavefront`` (:class:`Wavefront`) schedules it under the JIT variants, ``scalar``
      (:class:`ScalarPath`) under scalar ones.

    Parameters (set by the compiler):

    * ``weight_cutoff`` — a branch of the ray tree whose accumulated weight is below
      this is pruned (default 0.05/255). Pruned branches add up: on a RAYDEPTH 50 cluster
      of mirror-glass spheres 0.5/255 cost mae 1.03/255, the default about 0.5/255; scenes
      whose trees end early (all the examples, VMD exports) are unaffected.
    * ``ao`` — the ambient-occlusion term (an object with ``evaluate(...)``), or None.
    * ``pixel_mask`` — the pixels some geometry can reach (JIT variants), or None: all.
    """

    def __init__(self, props=None):
        mi.CppADIntegrator.__init__(self, props if props is not None else mi.Properties())
        self._weight_cutoff = 0.05 / 255
        self._ao = None
        self.level = None
        self.lights_room = None
        self.pixel_mask = None
        self.kernel_s = 0.0
        self._coverage = None                   # per-pixel primary-hit count of the last render

    # ------------------------------------------------------------ settings that reach rooms
    @property
    def weight_cutoff(self):
        return self._weight_cutoff

    @weight_cutoff.setter
    def weight_cutoff(self, value):
        self._weight_cutoff = value
        if self.level is not None:
            self.level.weight_cutoff = value

    @property
    def ao(self):
        return self._ao

    @ao.setter
    def ao(self, term):
        self._ao = term
        if self.lights_room is not None:
            self.lights_room.ao = term

    # ------------------------------------------------------------ set-up
    def setup(self, *, bsdf, cam: CameraFrame, raydepth: int, spp: int, settings, lights: List[LightSpec],
              planes: List[PlaneSpec], icyls: List[InfCylSpec], clip_planes: list, origin: np.ndarray,
              tables: dict, light_spheres: list, volumes=()):
        self.bsdf = bsdf
        self.cam = cam
        self.raydepth = int(raydepth)
        self.spp = int(spp)
        self.settings = settings
        self.lights = lights
        self.planes = planes
        self.icyls = icyls
        self.clip_planes = clip_planes          # list (per group) of (k,4) arrays, local frame
        self.origin = np.asarray(origin, np.float64)
        self.t = tables                         # Dr.Jit arrays (see compile_scene)
        self.light_spheres = light_spheres
        self.volumes = list(volumes)
        m = settings.trans_max_surfaces
        trans_budget = 2 ** 31 - 1 if m is None else int(m)
        # values that change between frames enter the kernels as opaque variables, not as
        # literals, so a new light colour or position does not recompile anything; the local
        # frame follows the camera, so everything expressed in it is opaque too
        light_sphere_geo = [(opaque3(mi.Point3f, c), opaque_float(r)) for (c, r, _) in light_spheres]
        clipping = Clipping(clip_planes)
        prims = Primitives(tables)
        analytic = Analytic(planes, icyls, clipping)
        neighbours = Neighbours(tables, prims, clipping)
        self.grid = grid_frame(tables)          # the sphere grid's frame and flags, or None
        self.sphere_grid = None if self.grid is None else \
            SphereGridWalk(self.grid, tables, prims, clipping, bsdf)
        self.closest = ClosestHit(tables, prims, clipping, neighbours, self.sphere_grid, analytic,
                                  light_sphere_geo, self.volumes)
        self.geometry = SurfaceGeometry(tables, analytic, settings)
        self.core_gate = ShadowCoreGate(cam)
        self.shadows = ShadowQuery(tables, bsdf, settings, prims, clipping, analytic, neighbours,
                                   self.sphere_grid, self.volumes, self.core_gate)
        self.lights_room = Lights(lights, settings, self.shadows)
        self.lights_room.ao = self._ao
        self.backdrop = Backdrop(settings, self.origin)
        self.level = WavefrontLevel(closest=self.closest, geometry=self.geometry, lights=self.lights_room,
                                    backdrop=self.backdrop, bsdf=bsdf, tables=tables, settings=settings,
                                    cam=cam, light_spheres=light_spheres, volumes=self.volumes,
                                    origin=self.origin, weight_cutoff=self._weight_cutoff)
        self.wavefront = Wavefront(level=self.level, cam=cam, raydepth=self.raydepth,
                                   trans_budget=trans_budget, bsdf=bsdf, backdrop=self.backdrop,
                                   lights=self.lights_room, core_gate=self.core_gate, grid=self.grid,
                                   volumes=self.volumes)
        self.scalar = ScalarPath(level=self.level, cam=cam, raydepth=self.raydepth, trans_budget=trans_budget)
        # the differentiable values (the API changes them in place)
        self.light_color = self.lights_room.color
        self.light_pos = self.lights_room.pos
        self.background = self.backdrop.background
        self.fog_color = self.backdrop.fog_color
        self.fog_density = self.backdrop.fog_density

    def set_core(self, core, core_scene):
        """Attach the shadow core (:mod:`tachyon2mi.compile.shadow_core`)."""
        self.core_gate.attach(core, core_scene, self.lights_room.point_positions())

    # ------------------------------------------------------------ whole image
    def render_image(self, scene, seed=0, spp=None, sample_offset=0):
        """Sum of the samples' colours per pixel (not yet divided), as a flat Float (H·W·3)
        (a numpy array under scalar variants)."""
        spp = self.spp if spp is None else int(spp)
        if backend.scalar():
            runner = self.scalar
            image = runner.render(scene, seed, spp, sample_offset, getattr(self, "progress_hook", None))
        else:
            runner = self.wavefront
            image = runner.render(scene, seed, spp, sample_offset, self.pixel_mask)
            self.last_traced = runner.last_traced
        self.kernel_s = runner.kernel_s
        self._coverage = runner.coverage
        self.last_levels = runner.last_levels
        return image

    # ------------------------------------------------------------ Mitsuba entry points
    def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
        cam = self.cam
        n = spp if spp else self.spp
        img = self.render_image(scene, seed=int(seed) if not isinstance(seed, int) else seed, spp=n)
        img = img * (1.0 / n)
        return mi.TensorXf(img, shape=(cam.height, cam.width, 3))

    def render_backward(self, scene, params, grad_in, sensor=0, seed=0, spp=0):
        with dr.scoped_set_flag(dr.JitFlag.SymbolicLoops, False):
            with dr.resume_grad():
                img = self.render(scene, sensor, seed, spp)
                dr.backward_from(img * grad_in)

    def render_forward(self, scene, params, sensor=0, seed=0, spp=0):
        with dr.scoped_set_flag(dr.JitFlag.SymbolicLoops, False):
            with dr.resume_grad():
                img = self.render(scene, sensor, seed, spp)
                dr.forward_to(img)
                return dr.grad(img)

    def traverse(self, cb):
        D = mi.ParamFlags.Differentiable
        for i, c in enumerate(self.light_color):
            cb.put(f"light_{i}_color", c, D)
        for i, (l, pos) in enumerate(zip(self.lights, self.light_pos)):
            # positions are in the compiler's local frame (world minus the camera centre)
            cb.put(f"light_{i}_" + ("direction" if l.kind == "directional" else "position"), pos,
                   D | mi.ParamFlags.Discontinuous)
        cb.put("fog_density", self.fog_density, D)
        cb.put("fog_color", self.fog_color, D)
        cb.put("background", self.background, D)

    def parameters_changed(self, keys=[]):
        pass

    def to_string(self):
        return f"TachyonIntegrator[lights={len(self.lights)}, raydepth={self.raydepth}]"


mi.register_integrator("tachyon", lambda props: TachyonIntegrator(props))

VARIANT = mi.variant()
