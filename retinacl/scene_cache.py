"""Loaded scenes cached on disk: a warm ``load_scene`` reads one file instead of parsing.

Parsing a scene file, building its primitives and reading its textures took ~30 ms of the
default render's ~0.3 s of warm host time (the eye chart: 56 quads, 14 textures); reading
the cached :class:`~retinacl.scene.Scene` back takes ~6 ms. An entry is a pickle under
``cache_dir("scene")``, one per scene file and the path it was given by (the scene keeps
that path as its source), holding the scene and what it was built from:

- the scene file's bytes (its sha256),
- every asset the loader opened (meshes, textures, spectrum CSVs: ``_Ctx.asset``) and every
  file trimesh looked for on its own (an OBJ's MTL and textures, a glTF's buffers and images:
  ``scene._recording_resolver``), by the sha256 of its bytes (or its absence),
- the source of the modules that build a scene (SCENE_MODULES), Python's and numpy's
  versions, and the installed copy (its package file's path, size and modification time) of
  each of trimesh, pillow and colour-science that was imported when it was built (a library
  that was not imported cannot have shaped the result),
- the loader's log lines (dropped degenerate triangles), said again on every load.

A hit needs all of them to match; anything else rebuilds the entry. A mesh scene read back
skips importing trimesh too (~0.3 s: the OBJ scene loads in ~20 ms instead of ~0.35 s). An
entry that cannot be read is removed with one warning and rebuilt (as retinacl.cache does).
Entries are pickles, loaded as trusted: like the compiled programs beside them, the cache folder
must be writable by its user only (~/.cache/retinacl is).
"""

from __future__ import annotations

import hashlib
import logging
import os
import pickle
import sys
from pathlib import Path
from typing import Callable

from .cache import discard, write_atomically
from .resources import cache_dir

FORMAT = 1
# The retinacl modules a scene load runs (tests/test_scene_cache.py checks that loading
# every packaged scene imports no other): their source is part of every entry's key.
SCENE_MODULES = ("scene", "primitives", "material", "structs", "status", "scene_colour", "spectrum", "texture",
                 "cache", "resources", "media")
# the libraries a scene's content can depend on (import names)
LIBRARIES = ("trimesh", "PIL", "colour")
SCENE_LOGGER = "retinacl.scene"

_CODE: list[str] = []


def code_fingerprint() -> str:
    """sha256 of the source of SCENE_MODULES (read once per process)."""
    if not _CODE:
        here = Path(__file__).parent
        h = hashlib.sha256()
        for name in SCENE_MODULES:
            h.update((here / f"{name}.py").read_bytes())
        _CODE.append(h.hexdigest())
    return _CODE[0]


def _digest(path: Path) -> str | None:
    """sha256 of the file's bytes; None where there is no file (one looked for and not found)."""
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except (FileNotFoundError, IsADirectoryError, NotADirectoryError):
        return None


def _library_identity(module: str) -> list | None:
    """The installed library's package file (path, size, mtime): an upgrade rewrites it. Found
    without importing the library, nor importlib.metadata (~14 ms)."""
    mod = sys.modules.get(module)
    spec = getattr(mod, "__spec__", None) if mod is not None else None
    if spec is None:
        from importlib.util import find_spec

        spec = find_spec(module)
    if spec is None or not spec.origin:
        return None
    try:
        st = os.stat(spec.origin)
    except OSError:
        return None
    return [spec.origin, st.st_size, st.st_mtime_ns]


def _environment() -> dict:
    import numpy

    return {"format": FORMAT, "code": code_fingerprint(), "python": sys.version, "numpy": numpy.__version__}


def entry_path(path: Path) -> Path:
    """The entry of the scene file at `path`: by the file it is and by the path as given, which
    the scene keeps as its source (and its assets' names are relative to)."""
    name = hashlib.sha256(f"{path.resolve()}\0{path}".encode()).hexdigest()[:32]
    return cache_dir("scene") / f"{name}.pkl"


class _Recorder(logging.Handler):
    def __init__(self):
        super().__init__(logging.DEBUG)
        self.records: list[tuple[int, str]] = []

    def emit(self, record):
        self.records.append((record.levelno, record.getMessage()))


def _stale(entry: dict, text_digest: str) -> str | None:
    """Why the entry does not describe this scene now (None: it does)."""
    if not isinstance(entry, dict) or entry.get("format") != FORMAT:
        return "format"
    env = _environment()
    for key in ("code", "python", "numpy"):
        if entry.get(key) != env[key]:
            return key
    if entry.get("text") != text_digest:
        return "text"
    for asset, digest in entry["assets"]:
        if _digest(Path(asset)) != digest:
            return f"asset {asset}"
    for module, identity in entry["libraries"].items():
        if _library_identity(module) != identity:
            return f"library {module}"
    return None


def _read(entry_file: Path, text_digest: str):
    """The cached scene, or None (a miss; an unreadable entry is removed)."""
    if not entry_file.exists():
        return None
    try:
        with open(entry_file, "rb") as fh:
            entry = pickle.load(fh)
        if _stale(entry, text_digest) is not None:
            return None
        scene = entry["scene"]
        log = logging.getLogger(SCENE_LOGGER)
        for level, message in entry["log"]:
            log.log(level, "%s", message)
        return scene
    except Exception as exc:   # noqa: BLE001 - whatever makes an entry unreadable, it is rebuilt
        discard(entry_file, exc)
        return None


def _write(entry_file: Path, entry: dict) -> None:
    # a folder that cannot be written or a scene that cannot be pickled only costs the rebuild
    write_atomically(entry_file, lambda fh: pickle.dump(entry, fh, protocol=pickle.HIGHEST_PROTOCOL),
                     errors=(Exception,))


def load(path: Path, text: bytes, build: Callable[[list], object]):
    """The scene of the file at `path` (its bytes `text`): from the cache when its entry still
    describes it, else ``build(assets)`` (which appends every asset Path it opens to `assets`)
    written back."""
    text_digest = hashlib.sha256(text).hexdigest()
    entry_file = entry_path(path)
    scene = _read(entry_file, text_digest)
    if scene is not None:
        return scene
    assets: list[Path] = []
    recorder = _Recorder()
    log = logging.getLogger(SCENE_LOGGER)
    log.addHandler(recorder)
    try:
        scene = build(assets)
    finally:
        log.removeHandler(recorder)
    entry = dict(_environment(), text=text_digest, scene=scene, log=recorder.records,
                 assets=[(str(a.resolve()), _digest(a)) for a in dict.fromkeys(assets)],
                 libraries={m: v for m in LIBRARIES if m in sys.modules and (v := _library_identity(m))})
    _write(entry_file, entry)
    return scene
