"""The scene cache (retinacl.scene_cache): a cached load is the scene a fresh parse builds,
and every input of the build - the file, its assets and the files trimesh opens on its own,
the loader's code, the libraries - invalidates it; damaged entries heal."""

from __future__ import annotations

import dataclasses
import json
import logging
import pickle
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from retinacl import scene as S
from retinacl import scene_cache
from retinacl.resources import scenes_dir

ASSETS = scenes_dir() / "assets"
HEAD = '[eye]\nposition = [0, 0, 0]\nlook_at = [0, 0, -1]\n'


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("RETINACL_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache" / "scene"


def parsed(path) -> S.Scene:
    """The scene built from the file, without the cache."""
    return S.from_dict(tomllib.loads(path.read_text()), base_dir=path.parent, source=str(path),
                       default_name=path.stem)


def same(x, y) -> bool:
    """Equal values, arrays compared element by element (exactly, dtype included)."""
    if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
        return (isinstance(x, np.ndarray) and isinstance(y, np.ndarray) and x.dtype == y.dtype
                and np.array_equal(x, y))
    if type(x) is not type(y):
        return False
    if isinstance(x, (list, tuple)):
        return len(x) == len(y) and all(same(a, b) for a, b in zip(x, y))
    if isinstance(x, dict):
        return x.keys() == y.keys() and all(same(x[k], y[k]) for k in x)
    if hasattr(x, "__dict__"):
        return same(vars(x), vars(y))
    return x == y


def assert_same_scene(a: S.Scene, b: S.Scene):
    for f in dataclasses.fields(S.Scene):
        assert same(getattr(a, f.name), getattr(b, f.name)), f.name


def never_build(monkeypatch):
    def fail(*a, **k):
        raise AssertionError("the scene was parsed, not read from its cache entry")
    monkeypatch.setattr(S, "from_dict", fail)


@pytest.mark.parametrize("name", [n for n in S.available_scenes()])
def test_a_cached_scene_is_the_scene_a_fresh_parse_builds(name, cache, monkeypatch):
    path = S.resolve_scene_path(name)
    first = S.load_scene(name)
    assert scene_cache.entry_path(path).exists()
    fresh = parsed(path)
    never_build(monkeypatch)
    again = S.load_scene(name)
    assert again is not first
    assert_same_scene(again, fresh)
    assert_same_scene(first, fresh)


def textured_scene(tmp_path):
    shutil.copy(ASSETS / "gradient.png", tmp_path / "tex.png")
    p = tmp_path / "tex.toml"
    p.write_text(HEAD + '[[material]]\nname = "m"\nalbedo = { texture = "tex.png" }\n'
                 '[[object]]\ntype = "quad"\nmaterial = "m"\ntranslate = [0, 0, -1]\n')
    return p


def test_a_changed_asset_rebuilds_the_scene(tmp_path, cache):
    p = textured_scene(tmp_path)
    before = S.load_scene(p).textures[0].texels.copy()
    from PIL import Image
    Image.fromarray(np.full((2, 4, 3), 255, np.uint8)).save(tmp_path / "tex.png")   # same size, other bytes
    after = S.load_scene(p).textures[0].texels
    assert not np.array_equal(before, after) and np.allclose(after, 1.0)


def test_a_changed_scene_file_rebuilds_the_scene(tmp_path, cache):
    p = textured_scene(tmp_path)
    assert np.allclose(S.load_scene(p).eye.look_at, [0, 0, -1])
    p.write_text(p.read_text().replace("look_at = [0, 0, -1]", "look_at = [0, 0, -2]"))
    assert np.allclose(S.load_scene(p).eye.look_at, [0, 0, -2])


@pytest.mark.parametrize("field, value", [("code", "another loader"), ("numpy", "0.0"), ("python", "2.7"),
                                          ("libraries", {"PIL": ["/elsewhere/PIL/__init__.py", 1, 2]}), ("format", -1)])
def test_an_entry_from_other_code_or_libraries_is_rebuilt(tmp_path, cache, monkeypatch, field, value):
    p = textured_scene(tmp_path)
    S.load_scene(p)
    entry_file = scene_cache.entry_path(p)
    entry = pickle.loads(entry_file.read_bytes())
    assert "PIL" in entry["libraries"]        # the texture's decoding imported pillow
    entry[field] = value
    entry["scene"] = "not a scene"            # served only if the stale entry were taken
    entry_file.write_bytes(pickle.dumps(entry))
    assert isinstance(S.load_scene(p), S.Scene)
    assert pickle.loads(entry_file.read_bytes())[field] != value      # written again


def test_a_damaged_entry_is_removed_and_rebuilt(tmp_path, cache, caplog):
    p = textured_scene(tmp_path)
    S.load_scene(p)
    entry_file = scene_cache.entry_path(p)
    entry_file.write_bytes(entry_file.read_bytes()[:100])
    with caplog.at_level(logging.WARNING, logger="retinacl.cache"):
        sc = S.load_scene(p)
    assert isinstance(sc, S.Scene) and any("unreadable" in r.getMessage() for r in caplog.records)
    assert isinstance(pickle.loads(entry_file.read_bytes())["scene"], S.Scene)


def test_the_loaders_warnings_are_said_on_every_load(tmp_path, cache, caplog):
    # a PLY (cached) with a degenerate triangle: the drop is reported when read from the cache too
    import trimesh
    trimesh.Trimesh(vertices=[[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0]], faces=[[0, 1, 2], [0, 1, 3]],
                    process=False).export(tmp_path / "deg.ply")
    p = tmp_path / "deg.toml"
    p.write_text(HEAD + '[[material]]\nname = "m"\nalbedo = 0.5\n'
                 '[[object]]\ntype = "mesh"\nfile = "deg.ply"\nmaterial = "m"\n')
    messages = []
    for _ in range(2):
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="retinacl.scene"):
            assert len(S.load_scene(p).faces) == 1
        messages.append([r.getMessage() for r in caplog.records if r.name == "retinacl.scene"])
    assert scene_cache.entry_path(p).exists()
    assert len(messages[0]) == 1 and "degenerate" in messages[0][0] and messages[1] == messages[0]


def obj_scene(tmp_path):
    """The packaged OBJ cube (its MTL names checker.png) copied beside a scene file."""
    for f in ("cube.obj", "cube.mtl", "checker.png"):
        shutil.copy(ASSETS / f, tmp_path / f)
    p = tmp_path / "obj.toml"
    p.write_text(HEAD + '[[object]]\ntype = "mesh"\nfile = "cube.obj"\n')
    return p


def test_an_obj_scene_notices_its_mtl_and_texture(tmp_path, cache, monkeypatch):
    """trimesh opens an OBJ's MTL and the MTL's texture itself: the entry checks them too."""
    p = obj_scene(tmp_path)
    assert np.allclose(S.load_scene(p).materials[0].albedo, 1.0)           # Kd 1 1 1
    entry = pickle.loads(scene_cache.entry_path(p).read_bytes())
    seen = {Path(a).name for a, _ in entry["assets"]}
    assert {"cube.obj", "cube.mtl", "checker.png"} <= seen, seen
    (tmp_path / "cube.mtl").write_text((tmp_path / "cube.mtl").read_text().replace("Kd 1 1 1", "Kd 0.5 0.5 0.5"))
    sc = S.load_scene(p)
    assert np.allclose(sc.materials[0].albedo, 128 / 255)                  # trimesh keeps 8-bit colours
    assert_same_scene(sc, parsed(p))
    from PIL import Image
    Image.fromarray(np.full((4, 4, 3), 255, np.uint8)).save(tmp_path / "checker.png")
    sc = S.load_scene(p)
    assert np.allclose(sc.textures[0].texels, 1.0)
    assert_same_scene(sc, parsed(p))
    never_build(monkeypatch)                                                  # and now unchanged: read back
    assert_same_scene(S.load_scene(p), sc)


def test_a_file_trimesh_looked_for_and_did_not_find_is_checked_too(tmp_path, cache):
    p = obj_scene(tmp_path)
    mtl = (tmp_path / "cube.mtl").read_text()
    (tmp_path / "cube.mtl").unlink()
    assert S.load_scene(p).materials[0].name != "cube/checker"              # no MTL: no file material
    (tmp_path / "cube.mtl").write_text(mtl)                                   # it appears
    assert S.load_scene(p).materials[0].name == "cube/checker"


def test_scene_modules_are_every_module_a_scene_load_runs(tmp_path):
    """The cache key hashes SCENE_MODULES: loading every packaged scene (cold) must import no
    other retinacl code, or a change there would be served stale."""
    code = ("import json, sys\nfrom pathlib import Path\nfrom retinacl import scene\n"
            "for n in scene.available_scenes(): scene.load_scene(n)\n"
            "here = Path(scene.__file__).parent\n"     # the code, not the data packages (retinacl.scenes)
            "print(json.dumps([m for m, mod in sys.modules.items() if m.startswith('retinacl.') and "
            "Path(getattr(mod, '__file__', None) or '/').parent == here]))")
    env = {"RETINACL_CACHE_DIR": str(tmp_path), "PATH": "", "HOME": str(tmp_path)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    imported = {m.removeprefix("retinacl.") for m in json.loads(out.stdout)}
    assert imported - {"scene_cache"} <= set(scene_cache.SCENE_MODULES), imported - set(scene_cache.SCENE_MODULES)
    assert "scene" in imported and "texture" in imported


def test_a_scene_that_cannot_be_cached_still_loads(tmp_path, cache, monkeypatch):
    p = textured_scene(tmp_path)

    def refuse(*a, **k):
        raise pickle.PicklingError("cannot pickle this")
    monkeypatch.setattr(scene_cache.pickle, "dump", refuse)
    assert isinstance(S.load_scene(p), S.Scene)
    assert not scene_cache.entry_path(p).exists() and not list(cache.glob("*.tmp*"))


def test_the_scene_keeps_the_path_it_was_loaded_by(tmp_path, cache, monkeypatch):
    p = textured_scene(tmp_path)
    monkeypatch.chdir(tmp_path)
    assert S.load_scene("tex.toml").source == "tex.toml"
    assert S.load_scene(p).source == str(p)                 # the same file by another path
    assert S.load_scene("tex.toml").source == "tex.toml"    # each read back from its own entry
    assert len(list(cache.glob("*.pkl"))) == 2
