"""Field analysis: chief ray and RMS geometric spot for objects at infinity.

For each field angle, rays parallel to the field direction are aimed through a
uniform (area-weighted, Vogel spiral) sample of the iris opening, traced forward to
the model's retina and to a flat plane through the retina vertex. The RMS spot radius
is the root-mean-square 3-D distance of the hits from their centroid.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .aim import aim, field_direction, sunflower
from .eye_trace import trace
from .status import Status, counts

DEFAULT_RAYS = 1024


@dataclass
class FieldResult:
    """One field's chief ray on the retina and its RMS spot, on the model's retina and on a flat one."""
    field_deg: float
    chief_y_mm: float
    chief_z_mm: float
    rms_spot_um: float
    rms_spot_flat_um: float
    rays_traced: int
    rays_on_retina: int
    rays_on_flat: int
    ray_status: dict          # how the pupil rays ended on the model's retina (OK, BLOCKED, ...)

    def to_dict(self):
        return asdict(self)


def rms_radius(points: np.ndarray) -> float:
    if len(points) == 0:
        return float("nan")
    centroid = points.mean(axis=0)
    return float(np.sqrt(np.mean(np.sum((points - centroid) ** 2, axis=-1))))


def field_rays(model, field_deg: float, n_rays: int = DEFAULT_RAYS):
    """(origins, directions, converged) of the chief ray (row 0) then n_rays pupil rays."""
    direction = field_direction(field_deg)
    stop_points = np.vstack([[0.0, 0.0], sunflower(n_rays, model.stop.semi_diameter_mm * (1 - 1e-9))])
    origins, converged = aim(model, direction, stop_points)
    return origins, np.tile(direction, (len(origins), 1)), converged


def analyse_field(model, field_deg: float, engine: str = "reference", n_rays: int = DEFAULT_RAYS,
                  device=None) -> FieldResult:
    origins, directions, converged = field_rays(model, field_deg, n_rays)
    on_model = trace(model, origins, directions, engine=engine, device=device)
    on_flat = trace(model.with_flat_retina(), origins, directions, engine=engine, device=device)
    if not (converged[0] and on_model.status[0] == Status.OK):
        raise ValueError(f"field {field_deg} deg: the chief ray cannot be traced to the retina "
                         f"({Status(int(on_model.status[0])).name}); the field is beyond this model's reach")
    ok = converged & on_model.ok
    ok_flat = converged & on_flat.ok
    ok[0] = ok_flat[0] = False  # the chief ray is not one of the pupil samples
    chief = on_model.position[0]
    return FieldResult(
        field_deg=float(field_deg), chief_y_mm=float(chief[1]), chief_z_mm=float(chief[2]),
        rms_spot_um=1000 * rms_radius(on_model.position[ok]),
        rms_spot_flat_um=1000 * rms_radius(on_flat.position[ok_flat]),
        rays_traced=int(n_rays), rays_on_retina=int(ok.sum()), rays_on_flat=int(ok_flat.sum()),
        ray_status=counts(np.where(converged, on_model.status, Status.MISSED)[1:]),
    )


def fovea(model, engine: str = "reference", device=None):
    """The retina point that images the fixation direction ([model] visual_axis_deg, (h, v)
    degrees of visual field, retinacl.retina convention): the chief ray through the pupil
    centre from that direction. None for a model without a visual axis."""
    from .retina import visual_direction

    if model.visual_axis_deg is None:
        return None
    d = -visual_direction(*model.visual_axis_deg)
    o, converged = aim(model, d, np.zeros((1, 2)))
    res = trace(model, o, d[None], engine=engine, device=device)
    if not (converged[0] and res.status[0] == Status.OK):
        raise ValueError(f"{model.source}: [model] key 'visual_axis_deg' = {list(model.visual_axis_deg)!r}: its chief "
                         f"ray does not reach the retina ({Status(int(res.status[0])).name})")
    return res.position[0]
