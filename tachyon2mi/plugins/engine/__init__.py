"""The rooms of the ``tachyon`` integrator (:mod:`..tachyon_integrator`), one job each.

Each module's first docstring says what it owns and what it may not touch; the
integrator's :meth:`setup` builds one object per room and hands it the tables and the
collaborators it needs (composition: no room reaches back into the integrator).

==================  =======================================================================
``common``          self-id encoding, spawn epsilon, the compiler's specs, root solvers
``primitives``      clip groups; per-primitive lookups and exact proxy roots
``analytic``        planes and infinite cylinders (unbounded, tested on every ray)
``neighbours``      the compiler's neighbour lists and reach spheres
``grid_walk``       the sphere grid's DDA: nearest sphere, spheres' shadow share
``closest_hit``     the nearest accepted hit: grid + mesh + lists + unstructured surfaces
``surface``         hit point and normals (double-precision refinement)
``shadows``         shadow rays with transparency; the jump; the shadow core's any-hit
``core_gate``       whether the shadow core pays (the probe) and may be used this render
``lights``          light directions, attenuation, spots, highlights, the light loop, AO
``backdrop``        background, fog, the fill of untraced pixels
``level``           one level of the ray tree: the hit's colour and its children
``wavefront``       the JIT render: pixels, per-render decisions, levels, compaction, image
``scalar_path``     the scalar-variant render, depth first through the same level
==================  =======================================================================

The objects refer one way, with no cycle: primitives ← analytic, neighbours, grid_walk ←
closest_hit, shadows (which reads core_gate's per-render flag) ← lights ← level ←
wavefront, scalar_path; the scheduler asks core_gate, with the lights, whether the core is
used this render. Nothing here derives from a variant's classes, so only the integrator
module is reloaded when the variant changes.
"""
