"""Paraxial (first-order) analysis of an eye model with 2x2 ray-transfer matrices.

Rays are (y, n u): height and reduced angle. Refraction by a surface of curvature c
between indices n and n' is [[1, 0], [-(n' - n) c, 1]], transfer over d in index n is
[[1, d / n], [0, 1]] (e.g. Atchison & Smith, Optics of the Human Eye, 2000, ch. 4).
For a system matrix [[A, B], [C, D]] the power is P = -C; focal lengths are n/P in
object space and n'/P in image space; cardinal points follow from A and D. The
entrance (exit) pupil is the paraxial image of the stop by the surfaces in front of
(behind) it. Positions are z in mm from the anterior corneal vertex.

Gradient-index media: the transfer through the medium is its numerically integrated
paraxial matrix (retinacl.grin.paraxial_matrix, d/dz (N0 y') = 2 N1 y), and refraction
at its boundaries uses its axial index N0 at the vertices.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


def _refraction(c, n1, n2):
    return np.array([[1.0, 0.0], [-(n2 - n1) * c, 1.0]])


def _transfer(d, n):
    return np.array([[1.0, d / n], [0.0, 1.0]])


def _vertex_index_before(model, i: int) -> float:
    """Index just in front of surface i's vertex (a gradient-index medium: its N0 there)."""
    k = model.medium_surface(i - 1) if i > 0 else -1
    if k >= 0 and model.surfaces[k].grin is not None:
        return model.grin_axial_index(k, float(model.vertex_z[i] - model.vertex_z[k]))
    return model.index_before(i)


def _medium_transfer(model, i: int, d: float, from_vertex: bool):
    """Transfer over d through the medium after surface i."""
    k = model.medium_surface(i)
    if k >= 0 and model.surfaces[k].grin is not None:
        if not (from_vertex and k == i):
            raise ValueError(f"{model.source}: a paraxial gap inside the gradient-index medium after "
                             f"{model.surfaces[k].name!r} that does not start at its vertex")
        from .grin import paraxial_matrix

        return paraxial_matrix(model.surfaces[k].grin, d, *model.index_scale_shift(k))
    return _transfer(d, model.index_after(i))


def _system(model, first: int, last: int, start_gap: float = 0.0, end_gap: float = 0.0):
    """Matrix from `start_gap` before surface `first` to `end_gap` after surface `last` (inclusive)."""
    M = _transfer(start_gap, model.index_before(first)) if start_gap else np.eye(2)
    for i in range(first, last + 1):
        s = model.surfaces[i]
        M = _refraction(s.curvature, _vertex_index_before(model, i), model.index_after(i)) @ M
        if i < last:
            M = _medium_transfer(model, i, s.thickness_mm, True) @ M
    if end_gap:
        M = _medium_transfer(model, last, end_gap, True) @ M
    return M


@dataclass
class Pupil:
    """A paraxial pupil: where it lies on the axis and its diameter."""
    z_mm: float
    diameter_mm: float


@dataclass
class ParaxialData:
    """The eye's first-order (Gaussian) optics: power, focal lengths, cardinal points and pupils."""
    power_D: float
    efl_mm: float              # equivalent focal length 1000 / power (object-space focal length in air)
    front_focal_length_mm: float   # n / P
    rear_focal_length_mm: float    # n' / P
    back_vertex_distance_mm: float  # last surface -> F'
    focal_point_z_mm: float         # F
    rear_focal_point_z_mm: float    # F'
    principal_point_z_mm: float     # P
    rear_principal_point_z_mm: float  # P'
    nodal_point_z_mm: float         # N
    rear_nodal_point_z_mm: float    # N'
    entrance_pupil: Pupil
    exit_pupil: Pupil
    defocus_at_retina_mm: float     # retina vertex minus paraxial image of infinity (F')

    def to_dict(self) -> dict:
        return asdict(self)


def analyse(model) -> ParaxialData:
    n_surf = len(model.surfaces)
    z = model.vertex_z
    n_obj = model.object_index
    n_img = model.vitreous_index
    (A, B), (C, D) = _system(model, 0, n_surf - 1)
    P = -C  # in mm^-1
    z_last = z[-1]
    f_obj, f_img = n_obj / P, n_img / P
    F_img = z_last + n_img * A / P
    F_obj = z[0] - n_obj * D / P
    P_obj, P_img = F_obj + f_obj, F_img - f_img
    N_obj, N_img = F_obj + f_img, F_img - f_obj

    i_stop = model.stop_index
    stop = model.stop
    z_stop = z[i_stop]
    # Entrance pupil: image of the stop by the surfaces in front of it.
    if i_stop == 0:
        ep = Pupil(float(z_stop), 2 * stop.semi_diameter_mm)
    else:
        gap = z_stop - z[i_stop - 1]
        (Af, Bf), _ = _system(model, 0, i_stop - 1, end_gap=gap)
        ep = Pupil(float(z[0] + Bf * n_obj / Af), float(2 * stop.semi_diameter_mm / Af))
    # Exit pupil: image of the stop by the surfaces behind it.
    if i_stop == n_surf - 1:
        xp = Pupil(float(z_stop), 2 * stop.semi_diameter_mm)
    else:
        gap = z[i_stop + 1] - z_stop
        (_, Br), (_, Dr) = _system(model, i_stop + 1, n_surf - 1, start_gap=gap)
        xp = Pupil(float(z_last - Br * n_img / Dr), float(2 * stop.semi_diameter_mm / Dr))
    return ParaxialData(
        power_D=float(1000 * P), efl_mm=float(1 / P), front_focal_length_mm=float(f_obj),
        rear_focal_length_mm=float(f_img), back_vertex_distance_mm=float(F_img - z_last),
        focal_point_z_mm=float(F_obj), rear_focal_point_z_mm=float(F_img),
        principal_point_z_mm=float(P_obj), rear_principal_point_z_mm=float(P_img),
        nodal_point_z_mm=float(N_obj), rear_nodal_point_z_mm=float(N_img),
        entrance_pupil=ep, exit_pupil=xp, defocus_at_retina_mm=float(model.retina_z - F_img),
    )
