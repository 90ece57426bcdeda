"""Progress bars (tqdm) for long host and device work."""

from __future__ import annotations


def bar(**kwargs):
    """``tqdm(**kwargs)``. Its write lock is a thread lock: tqdm's default adds a multiprocessing
    lock, whose creation (importing multiprocessing, a semaphore) cost every render ~4 ms; no
    retinacl bar is written from another process."""
    import threading

    from tqdm import tqdm

    if not _LOCKED:
        tqdm.set_lock(threading.RLock())
        _LOCKED.append(True)
    return tqdm(**kwargs)


_LOCKED: list = []
