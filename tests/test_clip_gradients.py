"""The scene and the cut mesh of ``python -m tachyon2mi.bench.clip_gradients``
(docs/native-features.md, clip-group Limits): closed forms, no rendering."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mitsuba")

from tachyon2mi.bench import clip_gradients as CG, gradient_scene as GS   # noqa: E402
from tachyon2mi.parser import parse_string   # noqa: E402


def test_clipped_scene_opens_the_sphere_towards_the_camera():
    """One clip group holding the sphere alone; the plane faces the camera (its normal is
    the view direction's opposite) and cuts an opening of radius √(0.6² − 0.456²) = 0.390."""
    s = parse_string(CG.scene_text((32, 24), "area", True))
    assert len(s.clip_groups) == 1
    assert list(np.asarray(s.geometry.spheres.clip)) == [0]
    n = np.asarray(CG.PLANE[:3])
    view = np.array([0.0, -0.45, 1.0])
    assert np.allclose(np.cross(n, view), 0) and n @ view < 0
    dist = (n @ GS.SPHERE_CENTER - CG.PLANE[3]) / np.linalg.norm(n)       # centre inside
    assert dist < 0 and abs(np.sqrt(GS.RADIUS ** 2 - dist ** 2) - 0.390) < 1e-3
    assert parse_string(CG.scene_text((32, 24), "area", False)).clip_groups == ()


def _boundary_edges(F):
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    u, count = np.unique(e, axis=0, return_counts=True)
    return u[count == 1]


def test_sphere_mesh_is_closed_or_cut_exactly_at_the_plane():
    """The whole mesh is closed (no boundary edge); the cut one keeps no vertex outside the
    plane and its boundary edges, the rim, lie on the plane, on the circle of radius 0.390
    around the centre's projection."""
    V, F, N = CG.sphere_mesh([], nu=24, nv=48)
    assert len(_boundary_edges(F)) == 0
    assert np.allclose(np.linalg.norm(N, axis=1), 1, atol=1e-12)
    V, F, _ = CG.sphere_mesh([CG.PLANE], nu=24, nv=48)
    n, d = np.asarray(CG.PLANE[:3]), CG.PLANE[3]
    assert (V @ n - d).max() <= 1e-9
    rim = np.unique(_boundary_edges(F).ravel())
    assert len(rim) >= 48
    assert np.abs(V[rim] @ n - d).max() <= 1e-9
    foot = GS.SPHERE_CENTER - (n @ GS.SPHERE_CENTER - d) / (n @ n) * n
    radius = np.linalg.norm(V[rim] - foot, axis=1)
    assert radius.max() <= 0.3905 and radius.min() >= 0.380      # chords of the circle, 48 a turn
