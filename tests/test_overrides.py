"""Tachyon's scene-changing flags (spec §1) applied to hand-built scenes."""
from __future__ import annotations


import pytest

from tachyon2mi.errors import SceneError
from tachyon2mi.model import AmbientOcclusion, Camera, Geometry, Scene, Settings
from tachyon2mi.overrides import (Overrides, apply, camera_sequence, frames, read_camfile)


def make_scene(**settings) -> Scene:
    return Scene(path="t.dat", resolution=(64, 48), camera=Camera(antialiasing=2, raydepth=6),
                 lights=(), textures=(), settings=Settings(**settings), geometry=Geometry())


def test_empty_overrides_return_the_same_scene():
    s = make_scene()
    assert apply(s, Overrides()) is s


def test_res_aasamples_raydepth():
    s = apply(make_scene(), Overrides(res=(800, 600), aasamples=12, raydepth=3))
    assert s.resolution == (800, 600) and s.loc is None
    assert (s.camera.antialiasing, s.camera.raydepth) == (12, 3)


def test_input_scene_is_not_modified():
    s = make_scene()
    apply(s, Overrides(res=(8, 8), shader_mode="low"))
    assert s.resolution == (64, 48) and s.settings.shader_mode == "full"


@pytest.mark.parametrize("mode", ["full", "medium", "low", "lowest"])
def test_shader_mode(mode):
    assert apply(make_scene(), Overrides(shader_mode=mode)).settings.shader_mode == mode


@pytest.mark.parametrize("f, scale", [(0.5, 0.5), (1.0, 1.0), (2.0, 1.0)])
def test_rescale_lights_only_below_one(f, scale):
    assert apply(make_scene(), Overrides(rescale_lights=f)).settings.light_scale == scale


def test_auto_skylight_sets_ao_and_light_scale():
    st = apply(make_scene(light_scale=0.3), Overrides(auto_skylight=0.7)).settings
    assert st.ao.color == (0.7, 0.7, 0.7) and st.ao.samples == 128
    assert st.light_scale == pytest.approx(0.3)        # max(0, 1 - 0.7), replacing the file's
    st = apply(make_scene(), Overrides(auto_skylight=1.5)).settings
    assert st.light_scale == 0.0


def test_add_skylight_keeps_lights_and_skylight_samples():
    st = apply(make_scene(light_scale=0.8), Overrides(add_skylight=0.4, skylight_samples=16)).settings
    assert st.ao == AmbientOcclusion((0.4, 0.4, 0.4), 16, None)
    assert st.light_scale == 0.8


def test_skylight_samples_alone_changes_the_files_ao():
    ao = AmbientOcclusion((1, 1, 1), 12, 0.2)
    st = apply(make_scene(ao=ao), Overrides(skylight_samples=64)).settings
    assert st.ao.samples == 64 and st.ao.rescale_direct == 0.2


@pytest.mark.parametrize("name", ["phong", "blinn", "blinn_fast", "null"])
def test_highlight(name):
    assert apply(make_scene(), Overrides(highlight=name)).settings.highlight == name


@pytest.mark.parametrize("ops, vmd, r3d", [
    (("vmd",), True, False),
    (("raster3d",), False, True),
    (("vmd", "raster3d"), True, True),
    (("vmd", "orig"), False, False),
    (("orig", "raster3d"), False, True),
])
def test_trans_flags(ops, vmd, r3d):
    st = apply(make_scene(), Overrides(trans=ops)).settings
    assert (st.trans_vmd, st.trans_raster3d) == (vmd, r3d)


def test_trans_orig_resets_the_files_flags():
    st = apply(make_scene(trans_vmd=True, trans_raster3d=True), Overrides(trans=("orig",))).settings
    assert not st.trans_vmd and not st.trans_raster3d


def test_trans_max_surfaces_shadow_filter_fog_normalfixup():
    st = apply(make_scene(fog_vmd=True), Overrides(trans_max_surfaces=3, shadow_filter=False,
                                                   fog_vmd=False, normal_fixup="guess")).settings
    assert st.trans_max_surfaces == 3 and st.shadow_filter is False
    assert st.fog_vmd is False and st.normal_fixup == "guess"
    assert apply(make_scene(), Overrides(fog_vmd=True)).settings.fog_vmd is True


@pytest.mark.parametrize("bad", [dict(res=(0, 5)), dict(aasamples=-1), dict(shader_mode="auto"),
                                 dict(highlight="cook"), dict(trans=("r3d",)),
                                 dict(normal_fixup="on"), dict(skylight_samples=0)])
def test_bad_values_are_refused(bad):
    with pytest.raises(ValueError):
        Overrides(**bad)


def test_camfile(tmp_path):
    cam = tmp_path / "a.cam"
    cam.write_text("0 0 1  0 1 0  0 0 -6\n\n# comment\n1 0 0  0 0 1  1 2 3\n")
    assert read_camfile(cam) == [((0, 0, 1), (0, 1, 0), (0, 0, -6)), ((1, 0, 0), (0, 0, 1), (1, 2, 3))]
    s = make_scene()
    cams = camera_sequence(s, cam)
    assert [c.center for c in cams] == [(0, 0, -6), (1, 2, 3)]
    assert cams[1].viewdir == (1, 0, 0) and cams[1].antialiasing == 2      # the rest is kept
    scenes = frames(s, Overrides(camfile=str(cam), aasamples=5))
    assert len(scenes) == 2 and scenes[1].camera.updir == (0, 0, 1)
    assert all(f.camera.antialiasing == 5 for f in scenes)
    assert frames(s, Overrides()) == [s]


def test_camfile_errors(tmp_path):
    bad = tmp_path / "bad.cam"
    bad.write_text("0 0 1 0 1 0 0 0\n")
    with pytest.raises(SceneError) as e:
        read_camfile(bad)
    assert e.value.line == 1 and "9 numbers" in e.value.message
    bad.write_text("0 0 1 0 1 0 0 0 x\n")
    with pytest.raises(SceneError, match="expected a number"):
        read_camfile(bad)
    with pytest.raises(SceneError, match="cannot open"):
        read_camfile(tmp_path / "missing.cam")
    (tmp_path / "empty.cam").write_text("\n")
    with pytest.raises(SceneError, match="no frames"):
        read_camfile(tmp_path / "empty.cam")


def test_tachyon_example_camfile(examples_dir):
    frames_ = read_camfile(examples_dir / "2balls.cam")
    assert len(frames_) > 100
    assert frames_[0] == ((0, 0, 1), (0, 1, 0), (0, 0, -6))
