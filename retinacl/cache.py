"""Caches of derived data that heal themselves.

An entry is one ``.npz`` file under ``$RETINACL_CACHE_DIR/<kind>/`` (retinacl.resources.
cache_dir). Reading an entry that is unreadable - empty, truncated, not a zip, a
damaged member, missing or wrong arrays, or rejected by the caller's check - removes
the file, logs one warning line (logger ``retinacl.cache``) and reports a miss, so the
caller rebuilds and writes it again; nobody has to delete a cache file by hand. Writes
go to a temporary file in the same folder and are renamed into place, so a reader never
sees half a file; a cache folder that cannot be written only costs the rebuild.

    from retinacl import cache
    value = cache.load_or_build(path, KEYS, build=..., to_arrays=..., from_arrays=...)

or, one step at a time: ``arrays = cache.load_npz(path, KEYS)`` (None on a miss) and
``cache.save_npz(path, **arrays)``; ``cache.write_atomically(path, write)`` for other formats.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

log = logging.getLogger("retinacl.cache")


def discard(path: str | Path, reason: BaseException | str) -> None:
    """Remove an unreadable cache entry and say so in one line."""
    path = Path(path)
    why = str(reason).strip().splitlines()[0] if str(reason).strip() else type(reason).__name__
    if isinstance(reason, BaseException):
        why = f"{type(reason).__name__}: {why}"
    try:
        path.unlink(missing_ok=True)
        action = "removed it; rebuilding"
    except OSError as exc:
        action = f"cannot remove it ({exc}); rebuilding"
    log.warning("retinacl: cache entry %s is unreadable (%s); %s", path, why, action)


def load_npz(path: str | Path, keys: Iterable[str]) -> dict | None:
    """The arrays `keys` of the cache entry at path, read in full; None when there is no
    entry or it is unreadable (then it is removed, with a warning)."""
    path = Path(path)
    if not path.exists():
        return None
    keys = list(keys)
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in keys if k not in z.files]
            if missing:
                raise KeyError(f"no arrays {', '.join(missing)} (has {', '.join(z.files) or 'none'})")
            return {k: np.array(z[k]) for k in keys}   # decompress now: a damaged member fails here
    except Exception as exc:   # noqa: BLE001 - whatever makes an entry unreadable, it is rebuilt
        discard(path, exc)
        return None


def write_atomically(path: str | Path, write: Callable, errors: tuple = (OSError,)) -> bool:
    """Write an entry with write(binary file) to a temporary file in its folder, then rename it
    into place (a reader never sees half a file); False if that raised one of `errors` (a folder
    that cannot be written: the cache is then only slower), the temporary file removed."""
    path = Path(path)
    tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp{path.suffix}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as fh:
            write(fh)
        os.replace(tmp, path)
        return True
    except errors as exc:
        log.debug("retinacl: cannot write cache entry %s: %s", path, exc)
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        return False


def save_npz(path: str | Path, **arrays) -> bool:
    """Write an entry atomically (write_atomically); False if the folder cannot be written."""
    return write_atomically(path, lambda fh: np.savez(fh, **arrays))


def load_or_build(path: str | Path, keys: Iterable[str], build: Callable[[], object],
                  to_arrays: Callable[[object], dict], from_arrays: Callable[[dict], object]):
    """(value, from_cache): the cached value if the entry reads and `from_arrays` accepts
    it (any exception it raises marks the entry unreadable), else build() written back."""
    arrays = load_npz(path, keys)
    if arrays is not None:
        try:
            return from_arrays(arrays), True
        except Exception as exc:   # noqa: BLE001
            discard(path, exc)
    value = build()
    save_npz(path, **to_arrays(value))
    return value, False


def load_or_build_json(path: str | Path, build: Callable[[], object]):
    """(value, from_cache) for a JSON-able value kept as the entry's one string array "json"
    (load_or_build: an entry that does not parse is removed and rebuilt)."""
    import json

    return load_or_build(path, ("json",), build, lambda v: {"json": np.array(json.dumps(v))},
                         lambda a: json.loads(str(a["json"])))
