"""Scene files: loading each mesh format, transforms, TOML round trip, the eye pose,
bad-input errors, degenerate triangles and the texture lookup (bilinear + sRGB)."""

from __future__ import annotations

import logging
import math
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from retinacl import primitives
from retinacl import scene as S
from retinacl.resources import scenes_dir
from retinacl.texture import (Texture, TextureAtlas, bilinear, load_texture, srgb8_to_linear, srgb_to_linear,
                              texels_from_image)

ASSETS = scenes_dir() / "assets"
CHECKER_A = srgb_to_linear(np.array([230, 200, 40]) / 255.0)
CHECKER_B = srgb_to_linear(np.array([20, 60, 160]) / 255.0)


def eye(**kw):
    d = {"position": [0.0, 0.0, 0.0], "look_at": [0.0, 0.0, -1.0]}
    d.update(kw)
    return d


def one_object(obj: dict, materials=(), base=ASSETS.parent, **top) -> S.Scene:
    d = {"eye": eye(), "material": list(materials) or [{"name": "m", "albedo": 0.5}], "object": [obj]}
    d.update(top)
    return S.from_dict(d, base_dir=base, source="test.toml")


# ---------------------------------------------------------------- formats
@pytest.mark.parametrize("fmt, n_vertices, has_uv, own_material", [
    ("obj", 24, True, True),     # 24 = per-side vertices of the cube (uv seams kept)
    ("ply", 24, True, False),
    ("stl", 36, False, False),   # STL is a triangle soup with no uv
    ("glb", 24, True, True),
])
def test_each_format_loads_textured_cube(fmt, n_vertices, has_uv, own_material):
    sc = S.load_scene(f"textured_{fmt}")
    name, first, count = sc.object_faces[0]
    assert count == 12
    faces = sc.faces[first:first + count]
    used = np.unique(faces)
    assert len(used) == n_vertices
    uv = sc.uv[used]
    assert np.all(np.isfinite(sc.vertices)) and sc.vertices.dtype == np.float64
    assert sc.faces.shape[1] == 3 and sc.face_material.shape == (len(sc.faces),)
    if has_uv:
        # each side of the cube spans [0, 1]^2 in uv (primitives.box, written by make_assets)
        assert uv.min() == pytest.approx(0.0) and uv.max() == pytest.approx(1.0)
        assert sorted(map(tuple, np.round(uv, 6))) == sorted(map(tuple, primitives.box()[3]))
    else:
        assert np.all(uv == 0.0)
    mat = sc.materials[sc.face_material[first]]
    assert np.all(sc.face_material[first:first + count] == sc.face_material[first])
    if own_material:
        assert mat.name == f"{name}/checker"
    if fmt != "stl":
        tex = sc.textures[mat.albedo_tex]
        assert tex.texels.shape == (16, 16, 3)
        # the checker's two colours, decoded from sRGB
        assert np.allclose(tex.texels[0, 0], CHECKER_A) and np.allclose(tex.texels[0, 4], CHECKER_B)
    else:
        assert mat.name == "plaster" and mat.albedo_tex == -1
        assert np.allclose(mat.albedo, [0.8, 0.75, 0.7])


def test_cube_geometry_is_the_same_in_every_format():
    # The cube of scenes/assets has edge 1 m, centred at the origin, in every file.
    for fmt in ("obj", "ply", "stl", "glb"):
        sc = one_object({"type": "mesh", "file": f"assets/cube.{fmt}", "material": "m"})
        assert np.allclose(sc.vertices.min(axis=0), -0.5) and np.allclose(sc.vertices.max(axis=0), 0.5)
        assert sc.face_areas.sum() == pytest.approx(6.0)
        # outward winding: face normal points away from the centre
        centres = sc.vertices[sc.faces].mean(axis=1)
        assert np.all(np.einsum("ij,ij->i", sc.face_normals, centres) > 0)


def test_all_packaged_scenes_load():
    names = S.available_scenes()
    assert {"textured_obj", "textured_ply", "textured_stl", "textured_glb", "primitives_room"} <= set(names)
    for n in names:
        sc = S.load_scene(n)
        if len(sc.faces) == 0:  # a background-only scene (uniform_radiance): something must still be seen
            assert sc.background is not None and np.all(sc.background > 0), n
            continue
        assert np.all(np.isfinite(sc.vertices))
        assert sc.faces.max() < len(sc.vertices)
        assert len(sc.device_materials()) == len(sc.materials)


def test_area_lights_lights_and_background():
    sc = S.load_scene("textured_stl")
    lamp = sc.material_index("lamp")
    assert set(sc.face_material[sc.emissive_faces]) == {lamp}
    assert sc.emissive_areas.sum() == pytest.approx(0.25)
    # one-sided Lambertian emitter: flux = pi A L
    assert sc.emissive_power.sum() == pytest.approx(math.pi * 0.25 * 50.0)
    assert sc.emissive_cdf[-1] == pytest.approx(1.0)
    assert sc.background is None and sc.units == "W sr^-1 m^-2"
    room = S.load_scene("primitives_room")
    assert list(room.lights["kind"]) == [S.LIGHT_POINT, S.LIGHT_DIRECTIONAL]
    d = room.lights["direction"][1]
    assert np.allclose(d, np.array([0.0, -1.0, -0.2]) / math.hypot(1.0, 0.2))
    assert np.allclose(room.lights["intensity"][0], [1.0, 0.9, 0.8])
    # the lamp faces down: its triangles' normals are -y
    lamp_faces = room.emissive_faces
    assert np.allclose(room.face_normals[lamp_faces], [0.0, -1.0, 0.0])
    obj = S.load_scene("textured_obj")
    assert np.allclose(obj.background, 0.05)


# ---------------------------------------------------------------- transforms
def test_translate_rotate_scale_numbers():
    # quad of size 2 x 1: corners (+-1, +-0.5, 0). scale 3, rotate 90 deg about y, then translate.
    sc = one_object({"type": "quad", "size": [2.0, 1.0], "material": "m", "scale": 3.0,
                     "rotate_deg": [0.0, 90.0, 0.0], "translate": [1.0, 2.0, -6.0]})
    # R_y(90): (x, y, z) -> (z, y, -x); the corner (1, 0.5, 0) -> 3 (0, 0.5, -1) + t
    assert np.allclose(sc.vertices[2], [1.0, 3.5, -9.0])
    assert np.allclose(sc.vertices[0], [1.0, 0.5, -3.0])
    # the front normal +z -> +x
    assert np.allclose(sc.normals, [1.0, 0.0, 0.0]) and np.allclose(sc.face_normals, [1.0, 0.0, 0.0])


def test_euler_order_is_x_then_y_then_z():
    # rotate_deg [90, 0, 90]: Rx(90) then Rz(90): e_x -> e_x -> e_y; e_y -> e_z -> e_z.
    sc = one_object({"type": "quad", "size": [2.0, 2.0], "material": "m", "rotate_deg": [90.0, 0.0, 90.0]})
    v0 = primitives.quad((2.0, 2.0))[0]
    expected = np.column_stack([-v0[:, 1] * 0 + v0[:, 2] * 0, v0[:, 0], v0[:, 1]])  # (x,y,0) -> (0, x, y)
    assert np.allclose(sc.vertices, expected)


def test_axis_angle_and_matrix_match_euler():
    base = {"type": "box", "size": [1.0, 2.0, 3.0], "material": "m"}
    euler = one_object(dict(base, rotate_deg=[0.0, 0.0, 30.0], translate=[1.0, 0.0, 0.0], scale=[2.0, 1.0, 1.0]))
    axis = one_object(dict(base, rotate_deg={"axis": [0.0, 0.0, 5.0], "angle": 30.0},
                           translate=[1.0, 0.0, 0.0], scale=[2.0, 1.0, 1.0]))
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    m = [[2 * c, -s, 0.0, 1.0], [2 * s, c, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
    mat = one_object(dict(base, matrix=m))
    assert np.allclose(euler.vertices, axis.vertices) and np.allclose(euler.vertices, mat.vertices)
    assert np.allclose(euler.normals, mat.normals)


def test_normals_use_inverse_transpose_and_mirrors_keep_front_faces():
    sc = one_object({"type": "sphere", "radius": 1.0, "segments": 16, "rings": 8, "material": "m",
                     "scale": [2.0, 1.0, 1.0]})
    v = sc.vertices
    expected = v * np.array([1 / 4.0, 1.0, 1.0])     # gradient of x^2/4 + y^2 + z^2
    expected /= np.linalg.norm(expected, axis=1, keepdims=True)
    assert np.allclose(sc.normals, expected)
    mirrored = one_object({"type": "box", "material": "m", "scale": [-1.0, 1.0, 1.0]})
    centres = mirrored.vertices[mirrored.faces].mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", mirrored.face_normals, centres) > 0)
    inward = one_object({"type": "box", "material": "m", "flip_normals": True})
    centres = inward.vertices[inward.faces].mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", inward.face_normals, centres) < 0)
    assert np.all(np.einsum("ij,ij->i", inward.normals, inward.vertices) < 0)


# ---------------------------------------------------------------- round trip
ODD_DICT = {
    "scene": {"name": "odd \"quoted\" \\ name é ✓", "units": "W sr^-1 m^-2", "background": [0.1, 1e-300, 3.0]},
    "eye": {"position": [0.0, -1.5, 2.25], "look_at": [1.0, 2.0, 3.0], "up": [0, 0, 1],
            "fixation_distance_m": math.inf},
    "material": [{"name": "a", "albedo": {"texture": "assets/checker.png", "scale": [0.5, 0.25, 1.0],
                                          "srgb": False, "wrap": "clamp"}, "two_sided": True},
                 {"name": "b", "emission": 12, "albedo": 0.1}],
    "object": [{"type": "quad", "material": "a", "rotate_deg": {"axis": [0, 1, 0], "angle": -12.5}},
               {"type": "mesh", "file": "assets/cube.glb",
                "matrix": [[1, 0, 0, 0.1], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}],
    "light": [{"type": "point", "position": [0, 1, 0], "intensity": 2.5}],
}


@pytest.mark.parametrize("name", ["textured_obj", "textured_glb", "primitives_room", "<odd>"])
def test_dict_toml_dict_round_trip(name, tmp_path):
    if name == "<odd>":
        d = ODD_DICT
    else:
        d = tomllib.loads((scenes_dir() / f"{name}.toml").read_text())
    text = S.to_toml(d)
    assert tomllib.loads(text) == d
    # and the written file loads to the same arrays as the dict
    path = tmp_path / "copy.toml"
    (tmp_path / "assets").symlink_to(ASSETS)
    S.save_scene(d, path)
    a = S.from_dict(d, base_dir=ASSETS.parent)
    b = S.load_scene(path)
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    assert np.array_equal(a.uv, b.uv) and a.to_dict() == b.to_dict() == d
    assert np.array_equal(a.eye.world_from_eye, b.eye.world_from_eye)


# ---------------------------------------------------------------- eye pose
def test_line_of_sight_is_eye_minus_z(rng):
    for _ in range(20):
        pos = rng.normal(size=3)
        look = pos + rng.normal(size=3) * 5
        up = rng.normal(size=3)
        sc = S.from_dict({"eye": {"position": pos.tolist(), "look_at": look.tolist(), "up": up.tolist()}})
        pose = sc.eye
        sight = (look - pos) / np.linalg.norm(look - pos)
        dist_mm = np.linalg.norm(look - pos) * 1000.0
        # look_at is at eye (0, 0, -distance in mm); the corneal vertex at the eye origin
        assert np.allclose(S.scene_to_eye(pose, look), [0.0, 0.0, -dist_mm], atol=1e-6)
        assert np.allclose(S.eye_to_scene(pose, [0.0, 0.0, -dist_mm]), look)
        assert np.allclose(S.eye_to_scene(pose, [0.0, 0.0, 0.0]), pos)
        assert np.allclose(S.eye_to_scene(pose, [0.0, 0.0, -1.0], direction=True), sight)
        assert np.allclose(pose.line_of_sight, sight)
        # the 4x4 matrix: homogeneous mm -> m, same as eye_to_scene
        p = rng.normal(size=3) * 10
        assert np.allclose((pose.world_from_eye @ np.append(p, 1.0))[:3], S.eye_to_scene(pose, p))
        assert np.allclose(pose.eye_from_world @ pose.world_from_eye, np.eye(4))
        r = pose.rotation
        assert np.allclose(r.T @ r, np.eye(3)) and np.linalg.det(r) == pytest.approx(1.0)
        # eye +y is up made orthogonal to the line of sight, in the plane of up and sight
        y = S.eye_to_scene(pose, [0.0, 1.0, 0.0], direction=True)
        assert np.dot(y, sight) == pytest.approx(0.0, abs=1e-12) and np.dot(y, up) > 0
        assert np.dot(np.cross(sight, up), y) == pytest.approx(0.0, abs=1e-9)


def test_eye_pose_numbers():
    # Looking along world -z with y up: eye axes equal world axes; 1 mm = 1e-3 m.
    sc = S.from_dict({"eye": {"position": [1.0, 2.0, 3.0], "look_at": [1.0, 2.0, -3.0],
                              "fixation_distance_m": 6.0}})
    m = sc.eye.world_from_eye
    assert np.allclose(m, [[1e-3, 0, 0, 1], [0, 1e-3, 0, 2], [0, 0, 1e-3, 3], [0, 0, 0, 1]])
    assert sc.eye.fixation_distance_m == 6.0
    # Looking along world +x: eye -z -> +x, eye +x (the eye's right) -> -z... right-handed
    sc = S.from_dict({"eye": {"position": [0.0, 0.0, 0.0], "look_at": [2.0, 0.0, 0.0]}})
    assert np.allclose(S.eye_to_scene(sc.eye, [1.0, 0.0, 0.0], direction=True), [0.0, 0.0, 1.0])
    assert np.allclose(S.eye_to_scene(sc.eye, [0.0, 0.0, 24.0]), [-0.024, 0.0, 0.0])   # retina side


# ---------------------------------------------------------------- bad input
def write_scene(tmp_path, text: str) -> Path:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    return p


HEAD = '[eye]\nposition = [0, 0, 0]\nlook_at = [0, 0, -1]\n[[material]]\nname = "m"\nalbedo = 0.5\n'


@pytest.mark.parametrize("body, key, value", [
    ("[scene]\ncolour = 3\n" + HEAD, "colour", "3"),
    (HEAD.replace("look_at = [0, 0, -1]", "look_at = [0, 0, -1]\nfov = 40"), "fov", "40"),
    (HEAD + 'shiny = true\n', "shiny", "True"),
    (HEAD + '[[object]]\ntype = "quad"\nmaterial = "m"\nsizes = [1, 2]\n', "sizes", "[1, 2]"),
    (HEAD + '[[object]]\ntype = "cone"\nmaterial = "m"\n', "type", "'cone'"),
    (HEAD + '[[object]]\ntype = "mesh"\nfile = "nowhere/bunny.ply"\nmaterial = "m"\n', "file", "'nowhere/bunny.ply'"),
    (HEAD + '[[material]]\nname = "t"\nalbedo = { texture = "missing.png" }\n', "texture", "'missing.png'"),
    (HEAD + '[[object]]\ntype = "mesh"\nfile = "nan.obj"\nmaterial = "m"\n', "file", "'nan.obj'"),
    (HEAD + '[[object]]\ntype = "mesh"\nfile = "points.obj"\nmaterial = "m"\n', "file", "'points.obj'"),
    (HEAD + '[[object]]\ntype = "mesh"\nfile = "empty.obj"\nmaterial = "m"\n', "file", "'empty.obj'"),
    (HEAD.replace("look_at = [0, 0, -1]", "look_at = [0, 0, 0]"), "look_at", "[0, 0, 0]"),
    (HEAD.replace("look_at = [0, 0, -1]", "look_at = [0, 0, -1]\nup = [0, 0, 2]"), "up", "[0, 0, 2]"),
    (HEAD + '[[object]]\ntype = "quad"\nmaterial = "papr"\n', "material", "'papr'"),
    (HEAD + '[[object]]\ntype = "quad"\nmaterial = "m"\ntranslate = [nan, 0, 0]\n', "translate", "[nan, 0, 0]"),
    (HEAD + '[[object]]\ntype = "sphere"\nmaterial = "m"\nradius = -1\n', "radius", "-1"),
    (HEAD + '[[object]]\ntype = "quad"\nmaterial = "m"\nscale = 2\nmatrix = [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n',
     "matrix", "[[1, 0, 0, 0]"),
    (HEAD + '[[light]]\ntype = "spot"\n', "type", "'spot'"),
    (HEAD.replace("albedo = 0.5", "albedo = -0.5"), "albedo", "-0.5"),
    ('[scene]\nunits = "nits"\n' + HEAD, "units", "'nits'"),
])
def test_bad_input_names_file_key_and_value(tmp_path, body, key, value):
    (tmp_path / "nan.obj").write_text("v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "points.obj").write_text("v 0 0 0\nv 1 0 0\n")
    (tmp_path / "empty.obj").write_text("")
    path = write_scene(tmp_path, body)
    with pytest.raises(S.SceneError) as err:
        S.load_scene(path)
    msg = str(err.value)
    assert str(path) in msg
    assert repr(key) in msg
    assert value in msg


def test_missing_file_and_unknown_scene_name():
    with pytest.raises(S.SceneError, match="no scene 'nonexistent_scene'"):
        S.load_scene("nonexistent_scene")
    with pytest.raises(S.SceneError, match="missing key 'eye'"):
        S.from_dict({}, source="x.toml")


def test_degenerate_triangles_dropped_and_counted(tmp_path, caplog):
    # two good triangles, one with a repeated vertex, one with three collinear vertices
    (tmp_path / "deg.obj").write_text(
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nv 2 2 0\nf 1 2 3\nf 2 4 3\nf 1 1 2\nf 1 4 5\n")
    path = write_scene(tmp_path, HEAD + '[[object]]\ntype = "mesh"\nfile = "deg.obj"\nmaterial = "m"\n')
    with caplog.at_level(logging.WARNING, logger="retinacl.scene"):
        sc = S.load_scene(path)
    assert len(sc.faces) == 2 and sc.face_areas.sum() == pytest.approx(1.0)
    msgs = [r.getMessage() for r in caplog.records if r.name == "retinacl.scene"]
    assert len(msgs) == 1 and re.search(r"dropped 2 degenerate \(zero-area\) triangles of 4", msgs[0])
    assert str(path) in msgs[0] and "deg.obj" in msgs[0]


# ---------------------------------------------------------------- textures
# gradient.png (make_assets.py), sRGB 8-bit, 4 wide x 2 high:
#   row 0 (top):    0, 64, 128, 255 (grey)
#   row 1 (bottom): red, green, blue, 10 (grey)
# Hand-computed sRGB decodings (IEC 61966-2-1):
#   64/255 = 0.250980 -> ((0.250980 + 0.055) / 1.055)^2.4 = 0.0512695
#   128/255 = 0.501961 -> 0.2158605
#   10/255 = 0.0392157 <= 0.04045 -> 0.0392157 / 12.92 = 0.0030353
L64, L128, L10 = 0.0512695, 0.2158605, 0.0030353


def gradient(wrap="repeat"):
    return load_texture(ASSETS / "gradient.png", srgb=True, wrap=wrap)


def test_srgb_decoding_hand_values():
    t = gradient()
    assert t.texels[0, :, 0] == pytest.approx([0.0, L64, L128, 1.0], abs=2e-7)
    assert t.texels[1, 3] == pytest.approx([L10] * 3, abs=2e-7)
    assert np.allclose(t.texels[1, 0], [1, 0, 0]) and np.allclose(t.texels[1, 2], [0, 0, 1])
    raw = load_texture(ASSETS / "gradient.png", srgb=False)
    assert raw.texels[0, 2, 0] == pytest.approx(128 / 255)


def test_srgb8_table_is_the_formula_bit_for_bit():
    """The 8-bit decoding table holds exactly srgb_to_linear(k / 255) for every code, and an
    image decodes to the same float64 texels through it as through the formula."""
    codes = np.arange(256, dtype=np.uint8)
    assert np.array_equal(srgb8_to_linear(codes), srgb_to_linear(codes / 255.0))
    image = np.random.default_rng(3).integers(0, 256, size=(37, 53, 3), dtype=np.uint8)
    texels = texels_from_image(Image.fromarray(image, "RGB"))
    assert texels.dtype == np.float64 and np.array_equal(texels, srgb_to_linear(image / 255.0))
    grey = texels_from_image(Image.fromarray(image[..., 0], "L"))      # grey replicated
    assert np.array_equal(grey, srgb_to_linear(np.repeat(image[..., :1], 3, axis=2) / 255.0))
    raw = texels_from_image(Image.fromarray(image[..., 0], "L"), srgb=False)   # the one-plane path, not sRGB
    assert raw.shape == image.shape and np.array_equal(raw, np.repeat(image[..., :1], 3, axis=2) / 255.0)


def test_a_png_texture_is_decoded_once_and_its_cache_misses_when_the_file_changes(tmp_path, monkeypatch, caplog):
    """load_texture caches a PNG's decoded pixels and mean by the file's bytes: a second load
    decodes nothing and gives the same texels and mean bit for bit (srgb on and off, 8- and
    16-bit); a file rewritten with other pixels misses; an unreadable entry is removed with a
    warning and decoded again. Other formats are decoded every time."""
    from retinacl import texture

    monkeypatch.setenv("RETINACL_CACHE_DIR", str(tmp_path / "cache"))
    decodes = []
    real = texture._decoded_pixels
    monkeypatch.setattr(texture, "_decoded_pixels", lambda source: decodes.append(1) or real(source))
    rng = np.random.default_rng(5)
    png = tmp_path / "t.png"

    def load_twice(srgb):
        n = len(decodes)
        first = load_texture(png, srgb=srgb, wrap="clamp")
        again = load_texture(png, srgb=srgb, wrap="clamp")
        assert len(decodes) == n + 1
        assert again.texels.dtype == np.float64 and np.array_equal(again.texels, first.texels)
        assert np.array_equal(again.mean(), first.texels.reshape(-1, 3).mean(axis=0)) and again.wrap == "clamp"
        return again

    codes = rng.integers(0, 256, size=(9, 13, 3), dtype=np.uint8)
    Image.fromarray(codes, "RGB").save(png)
    for srgb in (True, False):
        t = load_twice(srgb)
        assert np.array_equal(t.texels, srgb_to_linear(codes / 255.0) if srgb else codes / 255.0)
    Image.fromarray(255 - codes, "RGB").save(png)
    assert np.array_equal(load_twice(True).texels, srgb_to_linear((255 - codes) / 255.0))
    deep = rng.integers(0, 65536, size=(7, 5), dtype=np.uint16)
    Image.fromarray(deep).save(png)
    assert np.array_equal(load_twice(True).texels, srgb_to_linear(np.repeat(deep[..., None], 3, axis=2) / 65535.0))
    for entry in (tmp_path / "cache" / "texture").glob("*.npz"):
        entry.write_bytes(b"damaged")
    with caplog.at_level(logging.WARNING, logger="retinacl.cache"):
        n = len(decodes)
        assert np.array_equal(load_texture(png).texels, srgb_to_linear(np.repeat(deep[..., None], 3, axis=2) / 65535.0))
        assert len(decodes) == n + 1
    assert any("unreadable" in r.getMessage() for r in caplog.records)
    bmp = tmp_path / "t.bmp"
    Image.fromarray(codes, "RGB").save(bmp)
    n = len(decodes)
    assert np.array_equal(load_texture(bmp).texels, load_texture(bmp).texels) and len(decodes) == n + 2


def test_bilinear_hand_values():
    t = gradient()
    # texel (i, j) centre: u = (i + 0.5) / 4, v = 1 - (j + 0.5) / 2
    centres = [[(i + 0.5) / 4, 1 - (j + 0.5) / 2] for j in range(2) for i in range(4)]
    assert np.allclose(t.lookup(centres), t.texels.reshape(-1, 3))
    # a quarter of the way from texel (1, 0) to texel (2, 0): mix of *linear* values
    v = t.lookup([[(1.5 + 0.25) / 4, 0.75]])[0, 0]
    assert v == pytest.approx(0.75 * L64 + 0.25 * L128, abs=1e-7)
    assert v != pytest.approx(srgb_to_linear(0.75 * 64 / 255 + 0.25 * 128 / 255), abs=1e-4)
    # halfway between the rows under texel column 3: (1.0 + L10) / 2
    assert t.lookup([[3.5 / 4, 0.5]])[0, 0] == pytest.approx((1.0 + L10) / 2, abs=1e-7)
    # the centre of the 2x2 block of texels (1..2, 0..1): greys L64, L128 over green, blue
    c = t.lookup([[0.5, 0.5]])[0]
    grey = (L64 + L128) / 4
    assert c == pytest.approx([grey, grey + 0.25, grey + 0.25], abs=1e-7)
    # wrap: at u = 0, repeat mixes texel 3 and texel 0 halfway; clamp holds texel 0
    assert t.lookup([[0.0, 0.75]])[0, 0] == pytest.approx(0.5)
    assert gradient("clamp").lookup([[0.0, 0.75]])[0, 0] == pytest.approx(0.0)
    assert np.allclose(t.lookup([[2.0 + 1.5 / 4, 0.75 - 3.0]]), t.texels[0, 1])
    assert np.allclose(gradient("clamp").lookup([[-7.0, 9.0]]), t.texels[0, 0])
    assert np.all(np.isfinite(t.lookup([[np.nan, np.inf]])))


def test_atlas_matches_textures(rng):
    ts = [gradient(), load_texture(ASSETS / "checker.png", wrap="clamp")]
    atlas = TextureAtlas.pack(ts)
    assert atlas.texels.dtype == np.float32 and atlas.info.tolist() == [[0, 4, 2, 0], [8, 16, 16, 1]]
    uv = rng.uniform(-2, 3, size=(1000, 2))
    for k, t in enumerate(ts):
        assert np.allclose(atlas.lookup(k, uv), t.lookup(uv), atol=1e-6)


def test_scene_textures_are_found_and_decoded():
    sc = S.load_scene("textured_ply")
    m = sc.materials[sc.material_index("checker")]
    assert np.allclose(m.albedo, 0.9)
    tex = sc.textures[m.albedo_tex]
    # uv (0.1, 0.9) is in the top-left 4x4 square: colour A
    assert np.allclose(tex.lookup([[0.1, 0.9]]), CHECKER_A)
    glb = S.load_scene("textured_glb")
    back = glb.materials[glb.material_index("backdrop")]
    assert back.emission_tex >= 0 and np.allclose(back.emission, 0.5)
    assert len(glb.emissive_faces) == 2


# ---------------------------------------------------------------- texture kernel
def test_texture_kernel_matches_twin(cl_context, rng):
    """kernels/texture.cl against TextureAtlas.lookup (float64) on random and adversarial uv."""
    import pyopencl as cl
    from retinacl.device import build_program

    ctx, queue, _ = cl_context
    textures = [gradient(), load_texture(ASSETS / "checker.png", wrap="clamp"),
                Texture(rng.uniform(0, 1, size=(5, 7, 3)), "repeat"),
                Texture(rng.uniform(0, 1, size=(3, 1, 3)), "clamp")]
    atlas = TextureAtlas.pack(textures)
    n = 100_000
    uv = rng.uniform(-3, 4, size=(n, 2))
    special = np.array([np.nan, np.inf, -np.inf, 0.0, -0.0, 1.0, -1e-9, 1 - 1e-8, 1e6 + 0.3, -1e6 - 0.7,
                        0.125, 0.375, 0.5, 0.25, 3.0 / 7.0, 1.0 / 14.0, 1e-30])
    m = special.size
    uv[: m * m] = np.stack(np.meshgrid(special, special), axis=-1).reshape(-1, 2)
    uv = uv.astype(np.float32)
    ids = rng.integers(0, len(textures), size=n).astype(np.int32)
    ids[: 4 * m * m] = np.repeat(np.arange(4, dtype=np.int32), m * m)
    uv[m * m: 4 * m * m] = np.tile(uv[: m * m], (3, 1))
    prog = build_program(["test_texture.cl"], ctx=ctx, extra_include=[str(Path(__file__).parent / "cl")])
    mf = cl.mem_flags
    bufs = [cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a))
            for a in (atlas.texels, atlas.info, ids, uv)]
    out = np.empty((n, 3), dtype=np.float32)
    b_out = cl.Buffer(ctx, mf.WRITE_ONLY, out.nbytes)
    cl.Kernel(prog, "test_texture_lookup")(queue, (n,), None, *bufs, b_out)
    cl.enqueue_copy(queue, out, b_out)
    queue.finish()
    assert np.all(np.isfinite(out))
    expected = np.empty((n, 3))
    for k in range(len(textures)):
        sel = ids == k
        expected[sel] = atlas.lookup(k, uv[sel].astype(np.float64))
    err = np.abs(out - expected).max()
    assert err < 2e-6, err   # texels in [0, 1]: a few float32 ulps


def test_zero_area_is_decided_by_each_triangle_alone(tmp_path, caplog):
    """Issue 14: a mesh with one vertex at 1e15 m kept none of its ordinary triangles (the
    zero-area test was relative to the whole mesh's size). Now only degenerate triangles
    go, whatever else is in the mesh; the far triangle, a needle 1e15 m long and 1 m wide
    at its base, has an area too (5e14 m^2) and stays."""
    far = 1e15
    (tmp_path / "far.obj").write_text(
        f"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nv {far!r} 0 0\nv 2 2 0\n"
        "f 1 2 3\nf 2 4 3\nf 2 5 4\nf 1 1 2\nf 1 4 6\n")
    path = write_scene(tmp_path, HEAD + '[[object]]\ntype = "mesh"\nfile = "far.obj"\nmaterial = "m"\n')
    with caplog.at_level(logging.WARNING, logger="retinacl.scene"):
        sc = S.load_scene(path)
    assert len(sc.faces) == 3 and sc.face_areas[:2] == pytest.approx([0.5, 0.5])
    assert sc.face_areas[2] == pytest.approx(0.5 * (far - 1.0))
    assert any("dropped 2 degenerate" in r.getMessage() for r in caplog.records)
    # per triangle, in float64: tiny, huge and far-away triangles keep their area
    v = np.array([[0, 0, 0], [1e-9, 0, 0], [0, 1e-9, 0],            # a nanometre triangle
                  [1e12, 1e12, 0], [1e12 + 1, 1e12, 0], [1e12, 1e12 + 1, 0],   # unit triangle far away
                  [0, 0, 0], [1, 1, 1], [2, 2, 2],                    # collinear
                  [0, 0, 0], [1, 0, 0], [0.5, 1e-17, 0]])   # height 1e-17 of its own size: flat in float64
    f = np.arange(12).reshape(4, 3)
    assert S.zero_area(v, f).tolist() == [False, False, True, True]
