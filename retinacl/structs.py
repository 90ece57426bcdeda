"""Device structs, declared once as numpy dtypes; the C declarations are generated.

Only 4-byte scalar fields (and fixed arrays of them) are used, so the C layout has no
padding and matches the numpy layout byte for byte; tests/test_structs.py checks the
sizes and offsets against the compiler.
"""

from __future__ import annotations

import numpy as np

from .status import Status

f4, i4 = np.float32, np.int32

# Surface kinds (the `kind` field).
REFRACT, STOP, RETINA = 0, 1, 2
KIND_NAMES = {REFRACT: "refract", STOP: "stop", RETINA: "retina"}

# One optical surface in eye space (mm, +z into the eye). The sag is the conicoid
# c r^2 / (1 + sqrt(1 - (1+Q) c^2 r^2)) plus even-asphere terms a4 r^4 + a6 r^6 + ...
SURFACE_DTYPE = np.dtype(
    [
        ("c", f4),              # vertex curvature 1/R (0 for a plane)
        ("conic", f4),          # Q
        ("z_vertex", f4),       # vertex position on the axis
        ("semi_diameter2", f4), # squared clear semi-aperture (refracting surfaces, stop, plane retina)
        ("n_before", f4),       # index of the medium in front (toward the cornea)
        ("n_after", f4),        # index of the medium behind (toward the retina)
        ("decenter_x", f4),     # stop decentration (mm)
        ("decenter_y", f4),
        ("cos_extent", f4),     # curved retina: cosine of its half-angle at the conic centre
        ("kind", i4),           # REFRACT, STOP or RETINA
        ("n_asphere", i4),      # number of even-asphere terms used
        ("asphere", f4, (4,)),  # a4, a6, a8, a10
        # The medium after this surface against wavelength, for the per-lane wavelength
        # kernels (retinacl.dispersion): n(lambda; x) = (disp_a . B) P(x) + (disp_b . B),
        # B the basis of kernels/dispersion.cl; homogeneous media have disp_a = 0.
        ("disp_a", f4, (8,)),
        ("disp_b", f4, (8,)),
        # A gradient-index medium after this surface (retinacl.grin): grin_steps > 0 steps
        # per crossing, the profile P = sum n_ij r^(2i) z^j (z from this vertex) as
        # grin[5 i + j], and n = grin_scale P + grin_shift at the row's wavelength.
        ("grin_steps", i4),
        ("grin_scale", f4),
        ("grin_shift", f4),
        ("grin", f4, (15,)),
        # A decentred and/or tilted surface (frame = 1; HAVE_TILT in the kernels): local
        # coordinates are rot (p - (decenter_x, decenter_y, z_vertex)), rot the rows of the
        # world-to-local rotation; its aperture is then centred in the local frame.
        ("frame", i4),
        ("rot", f4, (9,)),
    ]
)

def float64_twin(dtype: np.dtype) -> np.dtype:
    """The same fields in float64 (ints kept): what the host reference tracer uses."""
    fields = []
    for name in dtype.names:
        sub = dtype.fields[name][0]
        base, shape = sub.subdtype if sub.subdtype is not None else (sub, ())
        fields.append((name, np.float64 if base == np.float32 else base, shape))
    return np.dtype(fields)


C_TYPES = {np.dtype(np.float32): "float", np.dtype(np.int32): "int", np.dtype(np.uint32): "uint"}

STRUCTS = {"Surface": SURFACE_DTYPE}
DEFINES: dict[str, int] = {}


def register_struct(name: str, dtype: np.dtype, defines: dict[str, int] | None = None):
    """Declare another device struct (and integer #defines) for the generated header.

    Modules that own a device struct (e.g. retinacl.bvh) call this at import time."""
    if name in STRUCTS and STRUCTS[name] != dtype:
        raise ValueError(f"device struct {name!r} declared twice with different layouts")
    for field in dtype.names:
        sub = dtype.fields[field][0]
        base = sub.subdtype[0] if sub.subdtype is not None else sub
        if base not in C_TYPES:
            raise TypeError(f"struct {name}.{field}: only 4-byte float/int/uint fields, got {base}")
    STRUCTS[name] = dtype
    DEFINES.update(defines or {})


def register_defines(defines: dict[str, int]):
    """Integer #defines for the generated header (constants shared by a module and its kernel
    file, e.g. the sampler's dimension numbers; or a module with device tables but no struct),
    declared once, in Python."""
    for k, v in defines.items():
        if DEFINES.get(k, v) != v:
            raise ValueError(f"#define {k} declared twice with different values ({DEFINES[k]}, {v})")
    DEFINES.update(defines)


def c_struct(name: str, dtype: np.dtype) -> str:
    lines = ["typedef struct {"]
    for field in dtype.names:
        sub, _ = dtype.fields[field]
        if sub.subdtype is not None:
            base, shape = sub.subdtype
            dims = "".join(f"[{n}]" for n in shape)
            lines.append(f"    {C_TYPES[base]} {field}{dims};")
        else:
            lines.append(f"    {C_TYPES[sub]} {field};")
    lines.append(f"}} {name};")
    return "\n".join(lines)


# Modules that declare device structs with register_struct(): imported before the
# header is generated, so every program sees every struct whatever was imported first.
STRUCT_MODULES = ("retinacl.scene", "retinacl.bvh", "retinacl.retina", "retinacl.pupil_region", "retinacl.sample",
                  "retinacl.pixel_filter", "retinacl.render_passes", "retinacl.spectrum", "retinacl.psf_kick",
                  "retinacl.media", "retinacl.spectral")


def c_header() -> str:
    """The generated C declarations every program starts with."""
    import importlib

    for module in STRUCT_MODULES:
        importlib.import_module(module)
    # registrations only add (a struct or define declared twice must agree), so their counts
    # name the header: built once, not on every build_program call (~0.15 ms each, 250 a cold render)
    key = (len(STRUCTS), len(DEFINES))
    if _HEADER.get("key") != key:
        _HEADER.update(key=key, text=_header_text())
    return _HEADER["text"]


_HEADER: dict = {}


def _header_text() -> str:
    parts = ["/* Generated by retinacl.structs: do not edit. */"]
    parts += [f"#define STATUS_{s.name} {int(s)}" for s in Status]
    parts += [f"#define SURFACE_{n.upper()} {k}" for k, n in KIND_NAMES.items()]
    # sorted: the header (and so every program's cache key) must not depend on the order in
    # which modules were imported (an API user importing retinacl.bvh first paid a recompile)
    parts += [f"#define {k} {v}" for k, v in sorted(DEFINES.items())]
    parts += [c_struct(name, dtype) for name, dtype in sorted(STRUCTS.items())]
    return "\n".join(parts) + "\n"
