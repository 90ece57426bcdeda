"""OpenCL devices and programs.

Device choice: ``RETINACL_DEVICE`` or ``--device`` picks one (``P:D`` platform and
device indices, or a case-insensitive part of the device or platform name). Without
it, the PoCL CPU device is used. When more than one device exists, the choice is
printed, never silent.

Programs: one program per feature set. The generated struct header is prepended,
``-I kernels/`` lets the ``.cl`` files include each other, features are ``-D`` macros,
and ``-cl-fast-relaxed-math`` is never used. Builds are cached per (device, source,
options) in memory and, on drivers without a kernel cache of their own (not PoCL), as device
binaries keyed also by every kernel file, on disk (``$RETINACL_CACHE_DIR/programs``); build
errors raise :class:`KernelBuildError` with the compiler log, whose ``#line`` directives
name the .cl file and line. ``prebuild_program`` starts a build in a background thread.
"""

from __future__ import annotations

import os
import sys
import warnings
from dataclasses import dataclass
from functools import lru_cache

from .resources import kernels_dir
from .structs import c_header


class DeviceError(RuntimeError):
    pass


class KernelBuildError(RuntimeError):
    pass


@dataclass(frozen=True)
class DeviceInfo:
    """An OpenCL device as `retinacl devices` lists it."""
    index: str
    platform: str
    name: str
    kind: str
    compute_units: int
    fp64: bool


def _cl():
    import pyopencl as cl

    return cl


def list_devices() -> list[tuple[DeviceInfo, object]]:
    cl = _cl()
    out = []
    try:
        platforms = cl.get_platforms()
    except cl.Error as exc:  # no ICD at all
        raise DeviceError(f"no OpenCL platform found ({exc}); install pocl-binary-distribution") from exc
    for p_index, platform in enumerate(platforms):
        for d_index, dev in enumerate(platform.get_devices()):
            kind = cl.device_type.to_string(dev.type)
            info = DeviceInfo(
                index=f"{p_index}:{d_index}",
                platform=platform.name.strip(),
                name=dev.name.strip(),
                kind=kind,
                compute_units=dev.max_compute_units,
                fp64=bool(dev.double_fp_config),
            )
            out.append((info, dev))
    return out


def _select(spec: str | None):
    devices = list_devices()
    if not devices:
        raise DeviceError("no OpenCL device found; install pocl-binary-distribution")
    if spec:
        spec_l = spec.lower()
        matches = [(i, d) for i, d in devices if i.index == spec]
        if not matches:
            matches = [(i, d) for i, d in devices if spec_l in i.name.lower() or spec_l in i.platform.lower()]
        if not matches:
            listing = "; ".join(f"{i.index} {i.name} ({i.platform})" for i, _ in devices)
            raise DeviceError(f"device {spec!r} (RETINACL_DEVICE/--device) matches none of: {listing}")
        return matches[0], devices, "asked for"
    pocl_cpu = [(i, d) for i, d in devices if "portable computing language" in i.platform.lower() and "CPU" in i.kind]
    return (pocl_cpu or devices)[0], devices, "default"


@lru_cache(maxsize=None)
def get_context(spec: str | None = None):
    """(context, queue, DeviceInfo) for the chosen device, made once per spec."""
    cl = _cl()
    spec = spec if spec is not None else os.environ.get("RETINACL_DEVICE") or None
    (info, dev), devices, how = _select(spec)
    if len(devices) > 1:
        print(
            f"retinacl: using OpenCL device {info.index} {info.name} [{info.platform}] ({how}; "
            f"{len(devices)} devices, see `retinacl devices`, choose with RETINACL_DEVICE or --device)",
            file=sys.stderr,
        )
    ctx = cl.Context([dev])
    queue = cl.CommandQueue(ctx)
    return ctx, queue, info


def feature_options(features: dict | None) -> list[str]:
    """-D options for a feature set: True -> -DNAME, numbers -> -DNAME=value, False/None -> nothing."""
    opts = []
    for name, value in sorted((features or {}).items()):
        if value is True:
            opts.append(f"-D{name}")
        elif value is False or value is None:
            continue
        else:
            opts.append(f"-D{name}={value}")
    return opts


def program_source(entry_files: tuple[str, ...]) -> str:
    includes = "\n".join(f'#include "{f}"' for f in entry_files)
    return c_header() + "#line 1 \"<program>\"\n" + includes + "\n"


def _build_source(ctx, source: str, options: tuple[str, ...]):
    cl = _cl()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pyopencl's "build succeeded with warnings" chatter
        try:
            return cl.Program(ctx, source).build(options=list(options))
        except cl.RuntimeError as exc:
            raise KernelBuildError(f"OpenCL build failed (options {' '.join(options)}):\n{exc}") from exc


def _program_key(ctx, source: str, options: tuple[str, ...], include_dirs) -> str:
    """The device, its driver, the source, the options and every .cl/.h file the includes can
    reach (a change of any kernel file rebuilds)."""
    import hashlib
    from pathlib import Path

    dev = ctx.devices[0]
    h = hashlib.sha256("\0".join([dev.name, dev.platform.name, dev.driver_version, dev.version, source,
                                   *options]).encode())
    for d in include_dirs:
        for f in sorted(Path(d).glob("*.[ch]*")):
            if f.suffix in (".cl", ".h"):
                h.update(f.name.encode() + f.read_bytes())
    return h.hexdigest()


@lru_cache(maxsize=None)
def _build(ctx, source: str, options: tuple[str, ...], include_dirs: tuple[str, ...] = ()):
    """The built program: on a device whose driver keeps no kernel cache of its own, from its
    binary in $RETINACL_CACHE_DIR/programs when there (one that fails to load is removed and
    the source built), else built from source and its binary stored."""
    import numpy as np

    from . import cache
    from .resources import cache_dir

    cl = _cl()
    if not _stores_binaries(ctx):
        return _build_source(ctx, source, options)
    key = _program_key(ctx, source, options, include_dirs)
    path = cache_dir("programs") / f"{key}.npz"
    cached = cache.load_npz(path, ("binary",))   # an unreadable entry: removed (a warning), a miss
    if cached is not None:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                return cl.Program(ctx, ctx.devices, [cached["binary"].tobytes()]).build(options=list(options))
        except cl.Error as exc:
            cache.discard(path, exc)   # a binary the driver refuses: removed (a warning), built from source
    program = _build_source(ctx, source, options)
    cache.save_npz(path, binary=np.frombuffer(program.get_info(cl.program_info.BINARIES)[0], np.uint8))
    return program


def _stores_binaries(ctx) -> bool:
    """Whether programs' binaries go to retinacl's disk cache: not on PoCL. Its own kernel
    cache answers a rebuild from source in ~0.05 s, and its binary, when asked for, first
    compiles every kernel of the program: 0.5-1.3 s for the small programs (this 2-core
    machine), holding Python's GIL, which stalled a render's host work behind a background
    build (the second render on a fresh machine took 5 s instead of 1.7). Without retinacl's
    copy a warm render's builds cost ~35 ms more, in the background thread (device.prebuild_program)."""
    return "portable computing language" not in ctx.devices[0].platform.name.lower()


def _build_arguments(entry_files, features, ctx, extra_include) -> tuple:
    if ctx is None:
        ctx = get_context()[0]
    includes = [str(kernels_dir())] + [str(d) for d in extra_include or []]
    options = tuple([f"-I{d}" for d in includes] + feature_options(features))
    return ctx, program_source(tuple(entry_files)), options, tuple(includes)


def build_program(entry_files, features: dict | None = None, ctx=None, extra_include: list[str] | None = None):
    """Build (or fetch from cache) the program made of `entry_files` (kernel file names); one
    that ``prebuild_program`` started is waited for (its build error raised here)."""
    args = _build_arguments(entry_files, features, ctx, extra_include)
    pending = _PENDING.get(args)
    if pending is None:
        return _build(*args)
    program = pending.result()      # interrupted (Ctrl-C): the build stays pending, for the next
    _PENDING.pop(args, None)        # call and for finish_background_builds
    return program


def prebuild_program(entry_files, features: dict | None = None, ctx=None, extra_include: list[str] | None = None):
    """Start ``build_program(...)`` in a background thread and return at once. OpenCL
    compilers release the GIL (pyopencl's clBuildProgram), so the host work before the program
    is needed (a render's PSF-kick tables and passing-pupil table) runs meanwhile: on a cold
    start the render program's compile (~0.7 s with PoCL) overlaps it instead of following it."""
    args = _build_arguments(entry_files, features, ctx, extra_include)
    if args not in _PENDING:
        _PENDING[args] = _builder().submit(_build, *args)


def run_in_background(task):
    """Run task() on the background build thread, after the builds started before it, and
    return its Future: device work whose result the host claims later (the passing-pupil
    table's build, retinacl.pupil_region.start_build), its kernels running while the host
    computes. finish_background_builds waits for it too."""
    future = _builder().submit(task)
    _TASKS.add(future)
    future.add_done_callback(_TASKS.discard)     # a finished task is its claimer's, not held here
    return future


def _builder():
    from concurrent.futures import ThreadPoolExecutor

    if not _BUILDER:
        _BUILDER.append(ThreadPoolExecutor(max_workers=1, thread_name_prefix="retinacl-build"))
    return _BUILDER[0]


def finish_background_builds() -> None:
    """Wait for the background builds and tasks still running (a prebuilt program nobody asked
    for, such as the passing-pupil table's when its table was cached): a process that ends
    without its interpreter's shutdown (cli.run) must not cut a compiler off while it writes its cache."""
    for pending in list(_PENDING.values()) + list(_TASKS):
        pending.exception()      # waits; an error belongs to whoever asks for that program or result


_PENDING: dict = {}          # (ctx, source, options, includes) -> Future of _build
_BUILDER: list = []          # the one background build thread, made on first use
_TASKS: set = set()          # Futures of run_in_background still running


_KERNELS: dict = {}


def kernel(program, name: str):
    """The kernel `name` of `program`, retrieved once (each retrieval costs a new object)."""
    key = (id(program), name)
    if key not in _KERNELS:
        _KERNELS[key] = (program, _cl().Kernel(program, name))  # keep the program alive with it
    return _KERNELS[key][1]
