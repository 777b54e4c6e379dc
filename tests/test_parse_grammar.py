"""One test per construct of the Tachyon scene grammar (spec §3)."""
import numpy as np
import pytest

from tachyon2mi import model
from tachyon2mi.errors import SceneError
from tachyon2mi.parser import parse_string

HEAD = "BEGIN_SCENE RESOLUTION 8 6\n"
TEX = "TEXTURE AMBIENT 0.1 DIFFUSE 0.9 SPECULAR 0 OPACITY 1 COLOR 1 0 0 TEXFUNC 0"
CAM = ("CAMERA ZOOM 2 ASPECTRATIO 1.5 ANTIALIASING 3 RAYDEPTH 7 CENTER 1 2 3 "
       "VIEWDIR 0 0 -1 UPDIR 0 1 0 END_CAMERA\n")


def P(body: str, **kw):
    return parse_string(HEAD + body, **kw)


def f32(x):
    return float(np.float32(x))


def test_minimal_scene_and_defaults():
    s = parse_string("BEGIN_SCENE RESOLUTION 8 6 END_SCENE")
    assert s.resolution == (8, 6)
    assert s.camera == model.Camera()          # no CAMERA block: the defaults of §3.2
    assert s.camera.zoom == 1 and s.camera.raydepth == 6 and s.camera.viewdir == (0, 0, 1)
    assert s.textures[0] is model.DEFAULT_TEXTURE
    assert s.settings.fog.mode == "off" and s.settings.background == (0, 0, 0)
    assert s.object_count() == 0
    assert s.loc.line == 1 and s.loc.col == 13


def test_camera_fields():
    s = P(CAM)
    c = s.camera
    assert (c.zoom, c.aspect, c.antialiasing, c.raydepth) == (2, 1.5, 3, 7)
    assert c.center == (1, 2, 3) and c.viewdir == (0, 0, -1) and c.updir == (0, 1, 0)
    assert c.frustum is None and c.projection == "perspective"


@pytest.mark.parametrize("word,proj", [("PERSPECTIVE", "perspective"),
                                       ("orthographic", "orthographic"), ("Fisheye", "fisheye")])
def test_camera_projection(word, proj):
    s = P(CAM.replace("CAMERA ", f"CAMERA PROJECTION {word} ", 1))
    assert s.camera.projection == proj
    assert f"projection_{proj}" in s.features


def test_camera_dof_and_frustum():
    s = P("CAMERA PROJECTION PERSPECTIVE_DOF FOCALLENGTH 3 APERTURE 0.02 ZOOM 1 ASPECTRATIO 1 "
          "ANTIALIASING 0 RAYDEPTH 6 CENTER 0 0 0 VIEWDIR 0 0 1 UPDIR 0 1 0 "
          "FRUSTUM -1 1 -0.5 0.5 END_CAMERA")
    c = s.camera
    assert c.projection == "perspective_dof" and c.aperture == f32(0.02) and c.focal_length == 3
    assert c.frustum == (-1, 1, -0.5, 0.5)      # left right bottom top (spec §3.2)
    assert "frustum" in s.features


def test_second_camera_resets_but_keeps_projection_and_aperture():
    first = ("CAMERA PROJECTION PERSPECTIVE_DOF FOCALLENGTH 3 APERTURE 0.5 ZOOM 4 ASPECTRATIO 2 "
             "ANTIALIASING 2 RAYDEPTH 3 CENTER 1 1 1 VIEWDIR 0 0 1 UPDIR 0 1 0 "
             "FRUSTUM -1 1 -1 1 END_CAMERA\n")
    second = ("CAMERA ZOOM 1 ASPECTRATIO 1 ANTIALIASING 0 RAYDEPTH 6 CENTER 0 0 0 "
              "VIEWDIR 0 0 1 UPDIR 0 1 0 END_CAMERA\n")
    c = P(first + second).camera
    assert c.projection == "perspective_dof" and c.aperture == 0.5
    assert c.zoom == 1 and c.frustum is None and c.focal_length == 1.0 and c.raydepth == 6


def test_shader_mode_all_words():
    s = P("SHADER_MODE MEDIUM SHADOW_FILTER_OFF TRANS_MAX_SURFACES 3 TRANS_RASTER3D TRANS_VMD "
          "FOG_VMD AMBIENT_OCCLUSION AMBIENT_COLOR 0.5 0.5 0.5 RESCALE_DIRECT 0.25 SAMPLES 12 "
          "END_SHADER_MODE")
    st = s.settings
    assert st.shader_mode == "medium" and not st.shadow_filter and st.trans_max_surfaces == 3
    assert st.trans_vmd and st.trans_raster3d and st.fog_vmd
    assert st.ao == model.AmbientOcclusion((0.5, 0.5, 0.5), 12, 0.25) and st.light_scale == 0.25
    assert "ao" in s.features
    st = P("SHADER_MODE LOWEST TRANS_VMD TRANS_ORIG SHADOW_FILTER_ON END_SHADER_MODE").settings
    assert st.shader_mode == "lowest" and not st.trans_vmd and st.shadow_filter
    assert P("SHADER_MODE AUTO END_SHADER_MODE").settings.shader_mode == "full"
    with pytest.raises(SceneError, match="expected a shader option"):
        P("SHADER_MODE FULL BOGUS END_SHADER_MODE")


def test_lights():
    s = P("LIGHT CENTER 1 2 3 RAD 0.5 COLOR 1 1 0\n"
          "LIGHT CENTER 0 0 0 RAD 0 ATTENUATION CONSTANT 1 LINEAR 0.5 QUADRATIC 0.25 COLOR 1 1 1\n"
          "SPOTLIGHT CENTER 0 5 0 RAD 0.1 DIRECTION 0 -1 0 FALLOFF_START 10 FALLOFF_END 20 "
          "COLOR 0 1 0\n"
          "SPOTLIGHT CENTER 0 5 0 RAD 0.1 DIRECTION 0 -1 0 FALLOFF_START 10 FALLOFF_END 20 "
          "ATTENUATION CONSTANT 1 LINEAR 0 QUADRATIC 0 COLOR 0 1 0\n"
          "DIRECTIONAL_LIGHT DIRECTION 0 0 1 COLOR 0.5 0.5 0.5\n")
    l0, l1, l2, l3, d = s.lights
    assert l0.center == (1, 2, 3) and l0.rad == 0.5 and l0.color == (1, 1, 0) and not l0.is_spot
    assert l1.attenuation == model.Attenuation(1, 0.5, 0.25)
    assert l2.is_spot and l2.spot_direction == (0, -1, 0) and (l2.falloff_start, l2.falloff_end) == (10, 20)
    assert l3.attenuation is not None
    assert isinstance(d, model.DirectionalLight) and d.direction == (0, 0, 1)
    assert {"spotlight", "attenuation"} <= s.features
    assert s.object_count() == 4                # directional lights are not counted
    with pytest.raises(SceneError, match="expected COLOR or ATTENUATION"):
        P("LIGHT CENTER 1 2 3 RAD 0.5 COLOUR 1 1 0")


def test_sky_light_background_gradient():
    s = P("SKY_LIGHT NUMSAMPLES 16 COLOR 0.2 0.3 0.4\nBACKGROUND 0.1 0.2 0.3\n"
          "BACKGROUND_GRADIENT SKY_ORTHO_PLANE UPDIR 0 0 1 TOPVAL 1 BOTTOMVAL -1 "
          "TOPCOLOR 1 1 1 BOTTOMCOLOR 0 0 0\n")
    assert s.settings.ao.samples == 16 and s.settings.ao.rescale_direct is None
    assert s.settings.background == (f32(0.1), f32(0.2), f32(0.3))
    g = s.settings.gradient
    assert g.kind == "sky_ortho_plane" and g.updir == (0, 0, 1) and g.topval == 1
    assert "gradient" in s.features
    with pytest.raises(SceneError, match="SKY_SPHERE or SKY_ORTHO_PLANE"):
        P("BACKGROUND_GRADIENT SKY_CUBE UPDIR 0 0 1 TOPVAL 1 BOTTOMVAL -1 TOPCOLOR 1 1 1 "
          "BOTTOMCOLOR 0 0 0")


@pytest.mark.parametrize("word,mode", [("LINEAR", "linear"), ("exp", "exp"), ("Exp2", "exp2"),
                                       ("OFF", "off")])
def test_fog(word, mode):
    s = P(f"FOG {word} START 1 END 5 DENSITY 0.5 COLOR 1 1 1")
    assert s.settings.fog.mode == mode and s.settings.fog.end == 5
    assert ("fog" in s.features) == (mode != "off")


def test_fog_unknown_word_keeps_mode_and_warns():
    s = P("FOG EXP START 0 END 1 DENSITY 1 COLOR 0 0 0\nFOG FUZZY START 0 END 2 DENSITY 1 "
          "COLOR 0 0 0")
    assert s.settings.fog.mode == "exp" and s.settings.fog.end == 2
    assert any("unknown fog type" in w.message for w in s.warnings)


def test_texture_body_full():
    s = P("TEXDEF t AMBIENT 0.2 DIFFUSE 0.7 SPECULAR 0.1 OPACITY 0.5 TRANSMODE R3D "
          "OUTLINE 0.3 OUTLINE_WIDTH 0.4 PHONG METAL 0.6 PHONG_SIZE 30 COLOR 1 0.5 0 "
          "TEXFUNC 9 img.ppm CENTER 1 2 3 ROTATE 4 5 6 SCALE 7 8 9 UAXIS 1 0 0 VAXIS 0 1 0\n"
          "SPHERE CENTER 0 0 0 RAD 1 t")
    t = s.textures[s.geometry.spheres.texture[0]]
    assert t.name == "t" and t.opacity == 0.5 and t.transmode_r3d
    assert (t.outline, t.outline_width) == (f32(0.3), f32(0.4))
    assert t.phong_type == "metal" and t.phong == f32(0.6) and t.phong_size == 30
    assert t.texfunc == 9 and t.image == "img.ppm" and t.image_path is None
    assert t.center == (1, 2, 3) and t.rotate == (4, 5, 6) and t.scale == (7, 8, 9)
    assert t.uaxis == (1, 0, 0) and t.vaxis == (0, 1, 0)
    assert {"texfunc9", "transparency", "outline"} <= s.features
    assert any("not found" in w.message for w in s.warnings)


def test_texture_body_defaults():
    s = P(f"SPHERE CENTER 0 0 0 RAD 1 {TEX}")
    t = s.textures[s.geometry.spheres.texture[0]]
    assert (t.phong, t.phong_size, t.phong_type) == (0, 100, "plastic")
    assert not t.transmode_r3d and t.outline == 0 and t.texfunc == 0


@pytest.mark.parametrize("fn,params", [
    (1, "CENTER 0 0 0 ROTATE 0 0 0 SCALE 1 1 1"), (6, "CENTER 0 0 0 ROTATE 0 0 0 SCALE 1 1 1"),
    (7, "x.ppm CENTER 0 0 0 ROTATE 0 0 0 SCALE 1 1 1"),
    (8, "x.ppm CENTER 0 0 0 ROTATE 0 0 0 SCALE 1 1 1"),
    (10, "x.ppm CENTER 0 0 0 ROTATE 0 0 0 SCALE 1 1 1 UAXIS 1 0 0 VAXIS 0 1 0 WAXIS 0 0 1"),
    (11, ""), (-1, ""),
])
def test_texfunc_parameter_lists(fn, params):
    s = P(f"SPHERE CENTER 0 0 0 RAD 1 TEXTURE AMBIENT 0 DIFFUSE 1 SPECULAR 0 OPACITY 1 "
          f"COLOR 1 1 1 TEXFUNC {fn} {params}\nSPHERE CENTER 0 0 0 RAD 2 {TEX}")
    assert len(s.geometry.spheres) == 2
    t = s.textures[s.geometry.spheres.texture[0]]
    assert t.texfunc == (fn if 0 <= fn <= 10 else 0)
    if fn == 10:
        assert t.waxis == (0, 0, 1)


def test_texalias():
    s = P("TEXDEF a AMBIENT 0 DIFFUSE 1 SPECULAR 0 OPACITY 1 COLOR 0 1 0 TEXFUNC 0\n"
          "TEXALIAS b a\nTEXALIAS c nothere\nSPHERE CENTER 0 0 0 RAD 1 b\n"
          "SPHERE CENTER 0 0 0 RAD 1 c")
    tex = s.geometry.spheres.texture
    assert s.textures[tex[0]].color == (0, 1, 0) and tex[1] == 0
    assert any("undefined texture 'nothere'" in w.message for w in s.warnings)


def test_imagedef():
    s = P("IMAGEDEF ::img FORMAT RGB24 RESOLUTION 2 1 2 ENCODING HEX f00 00ff00 00000000f "
          "ffffffff0000\n"
          "SPHERE CENTER 0 0 0 RAD 1 TEXTURE AMBIENT 0 DIFFUSE 1 SPECULAR 0 OPACITY 1 COLOR 1 1 1 "
          "TEXFUNC 10 ::img CENTER 0 0 0 ROTATE 0 0 0 SCALE 1 1 1 UAXIS 1 0 0 VAXIS 0 1 0 "
          "WAXIS 0 0 1")
    (im,) = s.images
    assert im.name == "::img" and im.resolution == (2, 1, 2) and im.data.shape == (2, 1, 2, 3)
    assert im.data.dtype == np.uint8
    assert im.data[0, 0, 0].tolist() == [255, 0, 0]      # 3 digits: nibble repeated
    assert im.data[0, 0, 1].tolist() == [0, 255, 0]
    assert im.data[1, 0, 0].tolist() == [0, 0, 0]        # 9 digits: 0x00f >> 4
    assert im.data[1, 0, 1].tolist() == [255, 255, 0]    # 12 digits: top byte
    t = s.textures[s.geometry.spheres.texture[0]]
    assert t.image == "::img" and t.image_path is None
    assert not any("not found" in w.message for w in s.warnings)
    assert {"imagedef", "texfunc10"} <= s.features
    bad = "IMAGEDEF ::i FORMAT RGB24 RESOLUTION 2 1 1 ENCODING HEX ff0000 ff00zz"
    with pytest.raises(SceneError, match="hex colour") as e:
        P(bad)
    assert (e.value.line, e.value.col) == (2, bad.index("ff00zz") + 1)


def test_objects_each_kind():
    s = P("SPHERE CENTER 1 2 3 RAD 0.5 " + TEX + "\n"
          "PLANE CENTER 0 0 0 NORMAL 0 1 0 " + TEX + "\n"
          "RING CENTER 0 0 0 NORMAL 0 0 1 INNER 0.5 OUTER 1 " + TEX + "\n"
          "CYLINDER CENTER 0 0 0 AXIS 0 1 0 RAD 0.5 " + TEX + "\n"
          "FCYLINDER BASE 0 0 0 APEX 0 2 0 RAD 0.25 " + TEX + "\n"
          "BOX MIN -1 -1 -1 MAX 1 1 1 " + TEX + "\n"
          "TRI V0 0 0 0 V1 1 0 0 V2 0 1 0 " + TEX + "\n"
          "STRI V0 0 0 0 V1 1 0 0 V2 0 1 0 N0 0 0 1 N1 0 0 1 N2 0 0 1 " + TEX + "\n"
          "VCSTRI V0 0 0 0 V1 1 0 0 V2 0 1 0 N0 0 0 1 N1 0 0 1 N2 0 0 1 C0 1 0 0 C1 0 1 0 "
          "C2 0 0 1 AMBIENT 0.1 DIFFUSE 0.9 SPECULAR 0 OPACITY 1 VCST\n"
          "SCAPE RES 4 5 SCALE 10 20 CENTER 0 0 0 " + TEX + "\n"
          "SCALARVOL MIN 0 0 0 MAX 1 1 1 DIM 2 2 2 FILE none.vol " + TEX + "\n")
    g = s.geometry
    assert g.spheres.center.tolist() == [[1, 2, 3]] and g.spheres.radius.tolist() == [0.5]
    assert g.planes.normal.tolist() == [[0, 1, 0]]
    assert g.rings.inner.tolist() == [0.5] and g.rings.outer.tolist() == [1]
    assert g.infinite_cylinders.axis.tolist() == [[0, 1, 0]]
    assert g.cylinders.apex.tolist() == [[0, 2, 0]] and g.cylinders.radius.tolist() == [0.25]
    assert g.boxes.min.tolist() == [[-1, -1, -1]]
    t = g.triangles
    assert t.kind.tolist() == [model.TRI, model.STRI, model.VCSTRI]
    assert t.vertices[0].tolist() == [[0, 0, 0], [1, 0, 0], [0, 1, 0]]
    assert t.normals[1, 2].tolist() == [0, 0, 1] and t.colors[2, 1].tolist() == [0, 1, 0]
    vtex = s.textures[t.texture[2]]
    assert vtex.ambient == f32(0.1) and vtex.texfunc == 0
    assert g.scapes[0].res == (4, 5) and g.scapes[0].scale == (10, 20)
    v = g.volumes[0]
    assert v.dim == (2, 2, 2) and v.file == "none.vol" and v.path is None
    assert {"scape", "scalarvol", "vcstri", "tri", "stri", "sphere"} <= s.features
    # every object counted except plane and infinite cylinder; scape 2*(m-1)*(n-1)
    assert s.object_count() == 1 + 1 + 1 + 1 + 3 + 24 + 1
    # locations point at the statement keywords
    assert s.location(g.spheres.loc, 0).line == 2
    assert s.location(t.loc, 2).line == 10 and s.location(t.loc, 2).col == 1


def test_polycylinder_expansion():
    s = P("POLYCYLINDER POINTS 3 0 0 0 1 0 0 1 1 0 RAD 0.1 " + TEX)
    g = s.geometry
    assert g.spheres.center.tolist() == [[0, 0, 0], [1, 0, 0], [1, 1, 0]]
    assert g.cylinders.base.tolist() == [[0, 0, 0], [1, 0, 0]]
    assert g.cylinders.apex.tolist() == [[1, 0, 0], [1, 1, 0]]
    assert np.all(g.cylinders.radius == f32(0.1)) and np.all(g.spheres.radius == f32(0.1))
    assert s.object_count() == 5


def test_vertexarray_trimesh_and_colors():
    s = P("VERTEXARRAY NUMVERTS 4 COORDS 0 0 0 1 0 0 1 1 0 0 1 0 "
          "NORMALS 0 0 1 0 0 1 0 0 1 0 0 1 TRIMESH 1 0 1 2 "
          "COLORS 1 0 0 0 1 0 0 0 1 1 1 1 " + TEX + " TRIMESH 1 0 2 3 END_VERTEXARRAY")
    t = s.geometry.triangles
    assert t.kind.tolist() == [model.STRI, model.VCSTRI]
    assert t.texture[0] == 0                       # default texture until a TEXTURE block
    assert s.textures[t.texture[1]].color == (1, 0, 0)
    assert t.vertices[1].tolist() == [[0, 0, 0], [1, 1, 0], [0, 1, 0]]
    assert t.colors[1].tolist() == [[1, 0, 0], [0, 0, 1], [1, 1, 1]]
    assert "vertexarray" in s.features


def test_vertexarray_tristrip_order():
    s = P("VERTEXARRAY NUMVERTS 5 COORDS " + " ".join(f"{k} 0 0" for k in range(5)) +
          " NORMALS " + "0 0 1 " * 5 + "TRISTRIP 5 0 1 2 3 4 END_VERTEXARRAY")
    v = s.geometry.triangles.vertices[:, :, 0].astype(int).tolist()
    # even t: (s[t], s[t+1], s[t+2]); odd t: (s[t+1], s[t], s[t+2])  (spec §3.7)
    assert v == [[0, 1, 2], [2, 1, 3], [2, 3, 4]]


def test_vertexarray_index_out_of_range():
    with pytest.raises(SceneError, match="out of range") as e:
        P("VERTEXARRAY NUMVERTS 3 COORDS 0 0 0 1 0 0 0 1 0 NORMALS 0 0 1 0 0 1 0 0 1 "
          "TRIMESH 1 0 1 3 END_VERTEXARRAY")
    assert e.value.line == 2 and e.value.col == len(
        "VERTEXARRAY NUMVERTS 3 COORDS 0 0 0 1 0 0 0 1 0 NORMALS 0 0 1 0 0 1 0 0 1 TRIMESH 1 0 1 ") + 1


def test_clip_groups():
    s = P("SPHERE CENTER 0 0 0 RAD 1 " + TEX + "\n"
          "START_CLIPGROUP NUMPLANES 2 0 0 1 0.5 1 0 0 0\n"
          "SPHERE CENTER 0 0 0 RAD 1 " + TEX + "\n"
          "TRI V0 0 0 0 V1 1 0 0 V2 0 1 0 " + TEX + "\n"
          "END_CLIPGROUP\nSPHERE CENTER 0 0 0 RAD 1 " + TEX + "\n")
    assert s.geometry.spheres.clip.tolist() == [-1, 0, -1]
    assert s.geometry.triangles.clip.tolist() == [0]
    assert s.clip_groups[0].planes.tolist() == [[0, 0, 1, 0.5], [1, 0, 0, 0]]
    assert "clip" in s.features


def test_mgffile_not_supported():
    with pytest.raises(SceneError, match="MGFFILE is not supported"):
        P("MGFFILE x.mgf")


def test_end_scene_optional_and_text_after_ignored():
    s = P("SPHERE CENTER 0 0 0 RAD 1 " + TEX)          # no END_SCENE, no final newline
    assert len(s.geometry.spheres) == 1
    s = P("SPHERE CENTER 0 0 0 RAD 1 " + TEX + "\nEND_SCENE total junk ### 1e99 nan")
    assert len(s.geometry.spheres) == 1


def test_bulk_arrays_are_contiguous_with_model_dtypes():
    s = P("PLANE CENTER 0 0 0 NORMAL 0 1 0 t\nRING CENTER 0 0 0 NORMAL 0 0 1 INNER 0 OUTER 1 t\n"
          "BOX MIN 0 0 0 MAX 1 1 1 t\nCYLINDER CENTER 0 0 0 AXIS 0 1 0 RAD 1 t\n"
          "SPHERE CENTER 0 0 0 RAD 1 t\nPOLYCYLINDER POINTS 2 0 0 0 1 1 1 RAD 1 t\n")
    g = s.geometry
    for kind in ("spheres", "cylinders", "infinite_cylinders", "planes", "rings", "boxes",
                 "triangles"):
        obj = getattr(g, kind)
        for f in obj.__dataclass_fields__:
            v = getattr(obj, f)
            arrs = (v.source, v.token) if f == "loc" else (v,)
            for a in arrs:
                assert a.flags["C_CONTIGUOUS"], (kind, f)
        assert obj.texture.dtype == np.int32 and obj.clip.dtype == np.int32
        assert obj.loc.token.dtype == np.int64 and obj.loc.source.dtype == np.int32
    assert g.spheres.center.dtype == np.float64 and len(g.spheres) == 3
