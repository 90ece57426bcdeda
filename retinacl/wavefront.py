"""Optical path length and the wavefront aberration W of one field (float64 reference).

Optical path length (OPL). ``eye_trace.trace_reference(..., record_path=True)`` returns
every surface point; segment k, from path[k] to path[k + 1], runs through the medium in
front of surface row k, whose index is that row's ``n_before`` in the model's surface
array *at the asked wavelength* (:func:`model_at_wavelength`): OPL = sum_k n_k |path[k+1]
- path[k]|. A gradient-index tracer may return the OPL of its curved segments (the
integral of n ds) as ``TraceResult.segment_opl`` ((steps, N), NaN where the segment is
homogeneous); those values then replace n_k |...| segment by segment.

Field. A point at field angle theta in the vertical meridian (``aim.field_direction``:
from above, imaged below the axis). Rays start on a plane normal to the field direction,
10 mm in front of the chief ray's starting point. Distant object (object vergence 0): a
plane wave, OPL 0 on that plane. Near object (object vergence V > 0 dioptres, the
"proximity" 1 / distance in metres): a point source S on the distant field's chief ray,
1000 / V mm in front of the chief ray's crossing of the model's first surface (where the
renderer's reverse-traced rays leave the eye, so V = 1 / t_hit for a scene hit at t_hit
metres along them); its rays start at the same plane's points p, along p - S, with OPL
n_object |p - S| there, and the start-plane irradiance falls as cos / |p - S|^2. The chief
ray (through the iris centre), its retina point P' and the reference sphere do not change
with V: V moves the image along the same chief ray, and W gains the defocus (and the small
changes of the other aberrations) of the object's conjugate.

Reference sphere. Centre P': the chief ray's (the ray through the iris centre) point on
the retina. Vertex E: where the chief ray's image-space line crosses the plane of the
paraxial exit pupil (``paraxial.analyse``); radius R = |P' - E| (optical design's
"reference to the exit pupil"). Each ray's image-space line meets the sphere at Q, the
root upstream of P'; its OPL to Q is its OPL to the last refracting surface plus n' t_Q
(t_Q signed: negative when Q lies in front of that surface, the virtual segment counted
in the vitreous index n'). Then

    W(ray) = OPL_chief(to E) - OPL_ray(to Q)

positive where the wavefront leads the reference sphere: a focus in front of the retina
(myopia) gives c(2,0) > 0, the sign of ANSI Z80.28 (M = -4 sqrt(3) c(2,0) / r^2 < 0).

Pupil coordinates.
* Zernike (``rays_at_iris``): a ray is labelled by where it crosses the iris,
  normalised by the iris radius, in the OSA/ANSI orientation (x to the examiner's right
  = -x of eye space, y up; Thibos et al. 2002). Every field's real exit pupil (an
  ellipse, shifted off the chief ray off axis, cut where the lens edge clips it) is the
  iris's image, so this maps it back onto the unit disc and the Zernike terms stay
  orthonormal at every field (Zemax's Zernike Standard coefficients with real ray
  aiming do the same). On axis it equals normalising over the real exit pupil up to the
  lens's pupil distortion. The exit pupil's semi-axes on the reference sphere are reported.
* PSF (``pupil_grid``): direction cosines (alpha, beta) of s = (P' - Q) / R on the axes
  of the retina's tangent plane at P' (x: +x of eye space, sagittal; y: +y of eye space
  projected onto the plane, meridional). The Debye integral over the sphere is then a
  Fourier transform onto that plane (Born & Wolf, Principles of Optics, 8.8.1).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace

import numpy as np

from . import conicoid, paraxial, trace64
from .aim import aim, field_direction
from .eye_trace import trace_reference
from .status import Status

START_BACK_MM = 10.0      # the plane-wave start plane lies this far upstream of the chief ray's start
JACOBIAN_STEP = 1e-4      # finite-difference step for the (entrance plane -> direction cosine) map
NEWTON_STEPS = 8
AIM_STEPS = 12            # Newton steps aiming a point source's rays through the iris


class FieldError(ValueError):
    """A field or pupil the model cannot image (says what to change)."""


class WavefrontWarning(UserWarning):
    """A wavefront result that holds, with a caveat (vignetting, coarse sampling)."""


def model_at_wavelength(model, wavelength_nm):
    """The model with its media at `wavelength_nm` (None: the model's design wavelength);
    a wavelength outside the model's dispersion range raises ModelError naming it."""
    if wavelength_nm is None or math.isclose(wavelength_nm, model.wavelength_nm, abs_tol=1e-9):
        return model
    return model.configured(wavelength_nm=float(wavelength_nm))


def optical_path_lengths(result, surfaces) -> np.ndarray:
    """(steps, N) OPL of every segment of a recorded trace (mm); see the module docstring."""
    path = result.path
    lengths = np.linalg.norm(np.diff(path, axis=0), axis=-1)
    opl = lengths * np.asarray(surfaces["n_before"], dtype=np.float64)[:, None]
    grin = getattr(result, "segment_opl", None)
    if grin is not None:
        grin = np.asarray(grin, dtype=np.float64)
        opl = np.where(np.isfinite(grin), grin, opl)
    return opl


def _subset(rays: "Rays", keep) -> "Rays":
    """The rays where `keep`."""
    return Rays(**{k: v[keep] for k, v in vars(rays).items()})


@dataclass
class Rays:
    """Rays of one field, referred to its reference sphere."""
    iris: np.ndarray          # (N, 2) normalised iris point, OSA orientation
    entrance: np.ndarray      # (N, 2) point on the start plane (mm from the chief ray, OSA orientation)
    cosines: np.ndarray       # (N, 2) direction cosines (alpha, beta) of P' - Q on the tangent-plane axes
    opd_mm: np.ndarray        # (N,) W
    sphere_point: np.ndarray  # (N, 3) Q
    direction: np.ndarray     # (N, 3) image-space unit direction
    retina_point: np.ndarray  # (N, 3)
    status: np.ndarray        # (N,) Status of the trace (the iris opened; see `inside`)
    ok: np.ndarray            # (N,) traced to the retina and met the reference sphere

    @property
    def inside(self) -> np.ndarray:
        """Passes the iris and every other aperture."""
        return self.ok & (np.sum(self.iris ** 2, axis=-1) <= 1.0)


class FieldWavefront:
    """Chief ray, reference sphere and ray traces of one field at one wavelength."""

    def __init__(self, model, field_deg: float, wavelength_nm: float | None = None, object_vergence_D: float = 0.0):
        self.model = model_at_wavelength(model, wavelength_nm)
        self.field_deg = float(field_deg)
        self.object_vergence_D = float(object_vergence_D)
        if not (math.isfinite(self.object_vergence_D) and self.object_vergence_D >= 0.0):
            raise FieldError(f"{model.source}: object vergence {object_vergence_D!r} D: give 1 / (object distance in "
                             f"metres), 0 for a distant object (virtual objects are not supported)")
        self.wavelength_nm = float(self.model.wavelength_nm if wavelength_nm is None else wavelength_nm)
        surfaces = self.model.surface_array(float64=True)
        self.i_stop = self.model.stop_index
        self.stop_radius_mm = self.model.stop.semi_diameter_mm
        self.stop_centre = np.array(self.model.stop.decentration_mm, dtype=np.float64)
        # The iris is opened for tracing (rays just outside it are traced for derivatives and
        # the pupil grid's edge); `Rays.inside` applies it from the recorded crossing.
        self.real_surfaces = surfaces
        self.surfaces = surfaces.copy()
        self.surfaces["semi_diameter2"][self.i_stop] = np.inf
        self.n_image = float(surfaces["n_before"][-1])
        self.n_object = float(surfaces["n_before"][0])
        self.direction = field_direction(self.field_deg)
        d = self.direction
        self.e1 = np.array([1.0, 0.0, 0.0])                     # start-plane axes: x of eye space ...
        self.e2 = np.array([0.0, d[2], -d[1]])                  # ... and the meridional axis normal to d

        origin, converged, chief = _chief_ray(self.model, surfaces, self.field_deg, d)
        if not (converged[0] and chief.status[0] == Status.OK):
            why = Status(int(chief.status[0])).name if converged[0] else "ray aiming did not converge"
            raise FieldError(f"{self.model.source}: field {self.field_deg:g} deg: the chief ray cannot reach the "
                             f"retina ({why}); this model cannot image it; ask for a smaller field "
                             f"(`retinacl eye {self.model.key} --field ...` lists the fields it reaches)")
        self.start = origin[0] - START_BACK_MM * d
        self.first_surface_point = chief.path[1, 0]    # where the reverse-traced chief ray leaves the eye
        self.source_point = None
        if self.object_vergence_D > 0.0:
            distance_mm = 1000.0 / self.object_vergence_D
            self.source_point = chief.path[1, 0] - distance_mm * d
            if (self.start - self.source_point) @ d < 1.0:
                raise FieldError(f"{self.model.source}: object vergence {self.object_vergence_D:g} D puts the object "
                                 f"{distance_mm:g} mm from the eye, inside the wavefront's start plane; use at most "
                                 f"{1000.0 / (START_BACK_MM + 1.0 + float((chief.path[1, 0] - origin[0]) @ d)):.0f} D")
        self.image_point = chief.position[0]
        d_chief = chief.direction[0]
        z_xp = paraxial.analyse(self.model).exit_pupil.z_mm
        self.radius_mm = float((self.image_point[2] - z_xp) / d_chief[2])
        self.sphere_vertex = self.image_point - self.radius_mm * d_chief
        retina = surfaces[-1]
        normal = conicoid.normal(self.image_point - [0.0, 0.0, float(retina["z_vertex"])], retina)
        self.normal = normal / np.linalg.norm(normal)           # into the eye
        self.axis_x = np.array([1.0, 0.0, 0.0])
        y = np.array([0.0, 1.0, 0.0]) - self.normal[1] * self.normal
        self.axis_y = y / np.linalg.norm(y)
        self._opl_chief = 0.0
        self._opl_chief = -float(self.rays_at_entrance([[0.0, 0.0]]).opd_mm[0])
        self._memo: dict = {}     # rim(n) and pupil_grid(samples): traced once per instance (read-only results)

    # -------------------------------------------------------------- tracing
    def _refer(self, res, surfaces):
        """(W, Q, ok) of traced rays: OPL to the reference sphere (module docstring)."""
        opl = optical_path_lengths(res, surfaces)
        t_q, Q, ok = self._sphere_crossing(res.path[-2], res)
        opl_q = np.sum(opl[:-1], axis=0) + self.n_image * t_q
        return self._opl_chief - opl_q, Q, ok

    def _sphere_crossing(self, B, res):
        """(t, Q, ok): where the last segment's line, through points B along the final
        directions, meets the reference sphere (the root nearer the exit pupil: Q = B + t d)."""
        d = res.direction
        rel = B - self.image_point
        b = np.sum(d * rel, axis=-1)
        disc = b * b - (np.sum(rel * rel, axis=-1) - self.radius_mm ** 2)
        t = -b - np.sqrt(np.maximum(disc, 0.0))
        return t, B + t[:, None] * d, (res.status == Status.OK) & (disc > 0)

    def _cosines(self, Q) -> np.ndarray:
        """Direction cosines (alpha, beta) of P' - Q on the tangent-plane axes."""
        s = (self.image_point - Q) / self.radius_mm
        return np.stack([s @ self.axis_x, s @ self.axis_y], axis=-1)

    def _start(self, p):
        """(origins, directions) of the rays through start-plane points p (N, 2)."""
        p = np.asarray(p, dtype=np.float64).reshape(-1, 2)
        origins = self.start + np.outer(-p[:, 0], self.e1) + np.outer(p[:, 1], self.e2)
        if self.source_point is None:
            return origins, np.broadcast_to(self.direction, origins.shape)
        return origins, origins - self.source_point

    def _trace(self, origins) -> Rays:
        origins = np.asarray(origins, dtype=np.float64)
        if self.source_point is None:
            directions, opl_start = np.broadcast_to(self.direction, origins.shape), 0.0
        else:
            directions = origins - self.source_point
            opl_start = self.n_object * np.linalg.norm(directions, axis=-1)
        res = trace64.trace(self.surfaces, origins, directions, record_path=True)
        W, Q, ok = self._refer(res, self.surfaces)
        W = W - opl_start
        at_stop = res.path[self.i_stop + 1][:, :2] - self.stop_centre
        iris = np.stack([-at_stop[:, 0], at_stop[:, 1]], axis=-1) / self.stop_radius_mm
        rel = origins - self.start
        entrance = np.stack([-rel @ self.e1, rel @ self.e2], axis=-1)
        return Rays(iris=iris, entrance=entrance, cosines=self._cosines(Q), opd_mm=W, sphere_point=Q,
                    direction=res.direction, retina_point=res.position, status=res.status, ok=ok)

    def rays_at_entrance(self, p) -> Rays:
        """Rays through points p (N, 2) of the start plane (mm from the chief ray, OSA orientation)."""
        p = np.asarray(p, dtype=np.float64).reshape(-1, 2)
        return self._trace(self.start + np.outer(-p[:, 0], self.e1) + np.outer(p[:, 1], self.e2))

    def retina_points_at_entrance(self, p) -> tuple[np.ndarray, np.ndarray]:
        """(retina points (N, 3), passes) of the rays through start-plane points p (N, 2): a
        trace through the real iris, without the path, OPL and reference sphere of
        ``rays_at_entrance`` (the geometric spot's rays; ~30 % of its cost)."""
        res = trace64.trace(self.real_surfaces, *self._start(p))
        return res.position, res.status == Status.OK

    def cosines_at_entrance(self, p) -> tuple[np.ndarray, np.ndarray]:
        """(direction cosines (N, 2), ok) of ``rays_at_entrance(p)`` from a trace without its
        path (the pupil grid's finite differences): the last segment's line is the one through
        the retina point along the final direction, so it meets the reference sphere at the same Q."""
        res = trace64.trace(self.surfaces, *self._start(p))
        _, Q, ok = self._sphere_crossing(res.position, res)
        return self._cosines(Q), ok

    def start_irradiance(self, p) -> np.ndarray:
        """Relative irradiance of the incoming wave on the start plane at points p (N, 2): 1
        for the plane wave; cos(psi) / |p - S|^2 times the chief ray's |p - S|^2 for a point source."""
        p = np.asarray(p, dtype=np.float64).reshape(-1, 2)
        if self.source_point is None:
            return np.ones(len(p))
        pts = self.start + np.outer(-p[:, 0], self.e1) + np.outer(p[:, 1], self.e2)
        v = pts - self.source_point
        r2 = np.sum(v * v, axis=-1)
        r0 = float((self.start - self.source_point) @ self.direction)
        return (v @ self.direction) / np.sqrt(r2) * r0 * r0 / r2

    def rays_at_iris(self, uv) -> Rays:
        """Rays aimed through normalised iris points uv (N, 2) (OSA orientation); rays that
        could not be aimed are not ok."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        if self.source_point is not None:
            return self._aim_from_source(uv)
        stop_points = np.stack([-uv[:, 0], uv[:, 1]], axis=-1) * self.stop_radius_mm
        origins, converged = aim(self.model, self.direction, stop_points)
        origins = origins - ((origins - self.start) @ self.direction)[:, None] * self.direction
        rays = self._trace(origins)
        rays.ok &= converged
        return rays

    def _aim_from_source(self, uv) -> Rays:
        """Rays from the point source through iris points uv: Newton's method on the start-plane
        point with a finite-difference Jacobian (aim.aim does the same for a plane wave)."""
        h = JACOBIAN_STEP
        c0, cx, cy = (self.rays_at_entrance(q).iris[0] for q in ([0.0, 0.0], [h, 0.0], [0.0, h]))
        J0 = np.stack([cx - c0, cy - c0], axis=-1) / h
        p = np.linalg.solve(J0, (uv - c0).T).T
        live = np.ones(len(uv), bool)
        for _ in range(AIM_STEPS):
            r0, rx, ry = (self.rays_at_entrance(q) for q in (p, p + [h, 0.0], p + [0.0, h]))
            err = r0.iris - uv
            live &= r0.ok & rx.ok & ry.ok
            J = np.stack([rx.iris - r0.iris, ry.iris - r0.iris], axis=-1) / h
            det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
            det = np.where(live & (np.abs(det) > 0), det, 1.0)
            dp = np.stack([J[:, 1, 1] * err[:, 0] - J[:, 0, 1] * err[:, 1],
                           -J[:, 1, 0] * err[:, 0] + J[:, 0, 0] * err[:, 1]], axis=-1) / det[:, None]
            p = p - np.where(live[:, None], np.clip(dp, -1.0, 1.0), 0.0)
            if np.max(np.abs(err[live]), initial=0.0) < 1e-13:
                break
        rays = self.rays_at_entrance(p)
        rays.ok &= live & (np.max(np.abs(rays.iris - uv), axis=-1) < 1e-9)
        return rays

    def refocus(self, grid: "PupilGrid", object_vergence_D: float) -> "PupilGrid":
        """The pupil grid of this (distant-object) field for an object at `object_vergence_D`,
        without tracing: W_V = W_0 - n_object (sqrt(t^2 + |e|^2) - t), the point source's
        spherical wave relative to the plane wave on the plane normal to the field direction
        through the entrance pupil's centre (the chief ray's crossing of the paraxial entrance
        pupil plane), t its distance from the source, e the sample ray's transverse position
        (the same on every such plane: the plane wave's rays are parallel); the amplitude is
        scaled by that plane's irradiance (t / sqrt(t^2 + |e|^2))^3.

        Why the entrance pupil: the first-order change of W is the change of the incident
        wave at the ray, exactly where the plane-wave ray and the point-source ray that meet
        the reference sphere at the same point cross each other, i.e. at the stop's image.
        Measured against ``FieldWavefront(..., object_vergence_D=V).pupil_grid(like=grid)``
        (Navarro, 3 mm, 0-30 deg, benchmarks/psf_kick.py): 0.0005 waves RMS at 2 D and 0.002
        at 4 D, where the same term on the start plane errs by 0.04 and 0.17 waves."""
        if self.source_point is not None or grid.object_vergence_D != 0.0 or grid.entrance_mm is None:
            raise FieldError("refocus starts from a distant object's pupil grid (object_vergence_D = 0)")
        V = float(object_vergence_D)
        if not (math.isfinite(V) and V >= 0.0):
            raise FieldError(f"object vergence {object_vergence_D!r} D: give 1 / (object distance in metres) >= 0")
        if V == 0.0:
            return grid
        d = self.direction
        z_ep = paraxial.analyse(self.model).entrance_pupil.z_mm
        pupil_centre = self.start + (z_ep - self.start[2]) / d[2] * d
        t = float((pupil_centre - (self.first_surface_point - 1000.0 / V * d)) @ d)
        e2 = np.sum(grid.entrance_mm ** 2, axis=-1)
        r = np.sqrt(t * t + e2)
        sphere = e2 / (r + t)                       # sqrt(t^2 + e^2) - t without cancellation
        m = grid.inside
        return replace(grid, opd_mm=np.where(m, grid.opd_mm - self.n_object * sphere, 0.0),
                       amplitude=np.where(m, grid.amplitude * (t / r) ** 1.5, 0.0), object_vergence_D=V)

    # -------------------------------------------------------------- pupil
    def rim(self, n: int = 64) -> Rays:
        """Rays through the iris edge (traced once per instance and n)."""
        if ("rim", n) not in self._memo:
            phi = 2 * np.pi * np.arange(n) / n
            self._memo["rim", n] = self.rays_at_iris(np.stack([np.cos(phi), np.sin(phi)], axis=-1) * (1 - 1e-12))
        return self._memo["rim", n]

    def exit_pupil(self, rim: Rays | None = None) -> dict:
        """The real exit pupil of this field on the reference sphere: semi-axes (mm) along the
        sagittal and meridional axes and its centre's offset from the chief ray."""
        rim = rim or self.rim()
        c = rim.cosines[rim.ok]
        lo, hi = c.min(axis=0), c.max(axis=0)
        chief = np.array([self.axis_x @ self._chief_s, self.axis_y @ self._chief_s])
        return {"semi_axis_sagittal_mm": float(self.radius_mm * (hi[0] - lo[0]) / 2),
                "semi_axis_meridional_mm": float(self.radius_mm * (hi[1] - lo[1]) / 2),
                "centre_offset_mm": [float(v) for v in self.radius_mm * ((hi + lo) / 2 - chief)],
                "reference_sphere_radius_mm": self.radius_mm,
                "vignetted_rim_fraction": float(1 - rim.ok.mean())}

    @property
    def _chief_s(self):
        return (self.image_point - self.sphere_vertex) / self.radius_mm

    def pupil_grid(self, samples: int, like: "PupilGrid | None" = None) -> "PupilGrid":
        """W and the pupil amplitude on a square grid of `samples` x `samples` direction
        cosines covering the exit pupil (cell centres), each sample an exact ray found by
        Newton's method on the start-plane point; `like`: on that grid's points instead (the
        same field at another object vergence, to compare W point by point).

        Amplitude: a plane wave of uniform irradiance fills the start plane; the power per
        solid angle at Q is |a|^2 = gamma / |det J| (J = d(alpha, beta)/dp, gamma = s . n of
        the tangent plane), and the Debye integral over d alpha d beta carries 1 / gamma, so
        the pupil function is sqrt(1 / (gamma |det J|)) exp(-i k W) (a point source: times
        the square root of its start-plane irradiance, ``start_irradiance``)."""
        if samples < 8:
            raise FieldError(f"pupil grid of {samples} samples: use at least 8")
        if like is None:
            if ("grid", samples) not in self._memo:
                self._memo["grid", samples] = self._pupil_grid(samples, None)
            return self._memo["grid", samples]
        return self._pupil_grid(samples, like)

    def _pupil_grid(self, samples: int, like: "PupilGrid | None") -> "PupilGrid":
        rim = self.rim()
        if not rim.ok.any():
            raise FieldError(f"field {self.field_deg:g} deg: no ray through the iris edge reaches the retina")
        c = rim.cosines[rim.ok]
        if like is None:
            centre = (c.min(axis=0) + c.max(axis=0)) / 2
            half = float(np.max(c.max(axis=0) - c.min(axis=0))) / 2 * (1 + 2.0 / samples)
            step = 2 * half / samples
        else:
            samples, step = like.samples, like.step
            centre = np.array([like.alpha[0] + like.alpha[-1], like.beta[0] + like.beta[-1]]) / 2
        axis = (np.arange(samples) - (samples - 1) / 2) * step
        A, B = np.meshgrid(centre[0] + axis, centre[1] + axis, indexing="xy")
        target = np.stack([A.ravel(), B.ravel()], axis=-1)

        # Affine start: least squares (alpha, beta) -> (p, iris) over the rim and the centre.
        ring = self.rays_at_iris(np.vstack([[0.0, 0.0], 0.5 * np.stack([np.cos(np.arange(8) * np.pi / 4),
                                                                          np.sin(np.arange(8) * np.pi / 4)], -1)]))
        fitset = [r for r in (ring, rim)]
        X = np.vstack([r.cosines[r.ok] for r in fitset])
        Y = np.vstack([np.hstack([r.entrance[r.ok], r.iris[r.ok]]) for r in fitset])
        M, *_ = np.linalg.lstsq(np.hstack([X, np.ones((len(X), 1))]), Y, rcond=None)
        guess = np.hstack([target, np.ones((len(target), 1))]) @ M
        keep = np.sum(guess[:, 2:] ** 2, axis=-1) < 1.3 ** 2   # cells that can hold pupil
        idx = np.flatnonzero(keep)
        p = guess[keep, :2]
        live = np.ones(len(p), bool)
        iris_before, det, final = None, None, None
        for _ in range(NEWTON_STEPS):
            r0 = self.rays_at_entrance(p)
            if iris_before is not None:
                # Cells whose ray ends outside the iris are not traced further: after a Newton
                # step the iris point moves less than it just did (quadratic convergence), so a
                # ray farther outside than twice that (and 1e-3) stays outside; failed rays too.
                moved = np.hypot(*(r0.iris - iris_before).T)
                stay = live & r0.ok & (np.hypot(*r0.iris.T) - 1.0 <= 2.0 * moved + 1e-3)
                idx, p, live, det, r0 = idx[stay], p[stay], live[stay], det[stay], _subset(r0, stay)
                err = r0.cosines - target[idx]
                if np.max(np.abs(err[live]), initial=0.0) < 1e-10 * step:
                    # converged: the amplitude keeps the last step's Jacobian (taken ~1e-6 of a
                    # cell away, far inside its own finite-difference error, JACOBIAN_STEP)
                    final = r0
                    break
            iris_before = r0.iris
            # the two neighbours in one trace, without the path: the Jacobian needs their
            # direction cosines alone
            c_xy, ok_xy = self.cosines_at_entrance(np.vstack([p + [JACOBIAN_STEP, 0.0], p + [0.0, JACOBIAN_STEP]]))
            (cx, cy), (okx, oky) = np.split(c_xy, 2), np.split(ok_xy, 2)
            live &= r0.ok & okx & oky
            J = np.stack([(cx - r0.cosines), (cy - r0.cosines)], axis=-1) / JACOBIAN_STEP
            err = r0.cosines - target[idx]
            det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
            det = np.where(live & (np.abs(det) > 0), det, 1.0)
            dp = np.stack([J[:, 1, 1] * err[:, 0] - J[:, 0, 1] * err[:, 1],
                           -J[:, 1, 0] * err[:, 0] + J[:, 0, 0] * err[:, 1]], axis=-1) / det[:, None]
            p = p - np.where(live[:, None], dp, 0.0)
        if final is None:
            final = self.rays_at_entrance(p)
        miss = np.max(np.abs(final.cosines - target[idx]), axis=-1)
        inside = live & final.inside & (miss < 1e-6 * step)
        gamma = np.abs((self.image_point - final.sphere_point) / self.radius_mm @ self.normal)
        irradiance = self.start_irradiance(p)
        amplitude = np.where(inside, np.sqrt(irradiance / (np.abs(det) * np.maximum(gamma, 1e-300))), 0.0)
        shape = (samples, samples)
        grid_amp, grid_w, grid_in = np.zeros(samples * samples), np.zeros(samples * samples), np.zeros(samples * samples, bool)
        grid_amp[idx], grid_w[idx], grid_in[idx] = amplitude, np.where(inside, final.opd_mm, 0.0), inside
        grid_p = np.zeros((samples * samples, 2))
        grid_p[idx] = np.where(inside[:, None], p, 0.0)
        if not grid_in.any():
            raise FieldError(f"field {self.field_deg:g} deg: no pupil sample reaches the retina")
        amp = grid_amp.reshape(shape)
        amp = amp / np.sqrt(np.mean(amp[grid_in.reshape(shape)] ** 2))
        return PupilGrid(alpha=centre[0] + axis, beta=centre[1] + axis, step=step, amplitude=amp,
                         opd_mm=grid_w.reshape(shape), inside=grid_in.reshape(shape),
                         wavelength_nm=self.wavelength_nm, n_image=self.n_image, field_deg=self.field_deg,
                         entrance_mm=grid_p.reshape(shape + (2,)), object_vergence_D=self.object_vergence_D)


def _chief_ray(model, surfaces, field_deg: float, d):
    """(origin, converged, recorded trace) of the field's chief ray: aimed through the stop's
    centre along the field direction, whatever the object vergence, so the wavefronts of one
    field at several vergences (the rule's geometric spot beside its pupil grid) aim it once.
    Remembered per model object (the shared wavefronts share one copy of it, field_wavefront)
    and field, for the last CHIEF_MEMO_SIZE; the model is held, so its id is not reused."""
    key = (id(model), float(field_deg))
    hit = _CHIEF_MEMO.get(key)
    if hit is not None and hit[0] is model and np.array_equal(hit[1], surfaces):
        return hit[2]
    origin, converged = aim(model, d, np.zeros((1, 2)))
    value = (origin, converged, trace_reference(surfaces, origin, d[None], record_path=True))
    _CHIEF_MEMO[key] = (model, surfaces.copy(), value)
    while len(_CHIEF_MEMO) > CHIEF_MEMO_SIZE:
        del _CHIEF_MEMO[next(iter(_CHIEF_MEMO))]
    return value


CHIEF_MEMO_SIZE = 64
_CHIEF_MEMO: dict = {}


def field_wavefront(model, field_deg: float, wavelength_nm: float | None = None,
                    object_vergence_D: float = 0.0) -> FieldWavefront:
    """``FieldWavefront(...)``, shared within the process per eye configuration (its float64
    surfaces at the wavelength and its source), field and object vergence, with its rim and
    pupil grids: a render's diffraction rule and its PSF-kick tables trace the same zones
    (the chief ray, the rim and a pupil grid, ~0.15 s a zone). Its results are read, never
    written, by their users; it holds its own copy of the model (an edit of the caller's object
    afterwards changes its key, not the shared wavefront). The LRU keeps at most
    FIELD_MEMO_SIZE wavefronts and FIELD_MEMO_BYTES of their grids (bounded memory)."""
    import copy

    m = model_at_wavelength(model, wavelength_nm)
    key = (m.source, m.surface_array(float64=True).tobytes(), float(m.wavelength_nm), float(field_deg),
           float(object_vergence_D))
    fw = _FIELD_MEMO.pop(key, None)
    if fw is None:
        # one copy per configuration, shared by its fields (a deepcopy each otherwise, 14 a cold render)
        own = _MODEL_COPIES.pop(key[:3], None)
        _MODEL_COPIES[key[:3]] = own = copy.deepcopy(m) if own is None else own
        while len(_MODEL_COPIES) > FIELD_MEMO_SIZE:
            del _MODEL_COPIES[next(iter(_MODEL_COPIES))]
        fw = FieldWavefront(own, field_deg, None, object_vergence_D)
    _FIELD_MEMO[key] = fw                 # most recently used last
    while len(_FIELD_MEMO) > 1 and (len(_FIELD_MEMO) > FIELD_MEMO_SIZE or _memo_bytes() > FIELD_MEMO_BYTES):
        del _FIELD_MEMO[next(iter(_FIELD_MEMO))]
    return fw


def _memo_bytes() -> int:
    """Bytes of the pupil grids the shared wavefronts hold."""
    return sum(sum(a.nbytes for a in vars(g).values() if isinstance(a, np.ndarray))
               for fw in _FIELD_MEMO.values() for k, g in fw._memo.items() if k[0] == "grid")


FIELD_MEMO_SIZE = 16                # wavefronts kept: a render's zones (7 for the default framing) and more
FIELD_MEMO_BYTES = 64 * 2 ** 20     # their grids' memory (a 64-sample grid is 0.14 MB, a 512-sample one 8.7 MB)
_FIELD_MEMO: dict = {}
_MODEL_COPIES: dict = {}            # (source, surfaces, wavelength) -> the wavefronts' own copy of the model


@dataclass
class PupilGrid:
    """Pupil function samples on a square grid of direction cosines (rows: beta, columns: alpha)."""
    alpha: np.ndarray
    beta: np.ndarray
    step: float
    amplitude: np.ndarray     # RMS 1 over the pupil, 0 outside
    opd_mm: np.ndarray        # W (0 outside)
    inside: np.ndarray
    wavelength_nm: float
    n_image: float
    field_deg: float
    entrance_mm: np.ndarray | None = None   # (samples, samples, 2) start-plane point of each sample's ray
    object_vergence_D: float = 0.0

    @property
    def samples(self) -> int:
        return len(self.alpha)

    def without_aberration(self) -> "PupilGrid":
        """The same pupil (shape and amplitude) with W = 0: the diffraction limit."""
        return replace(self, opd_mm=np.zeros_like(self.opd_mm))

    def max_step_waves(self) -> float:
        """Largest change of W between neighbouring pupil samples, in waves."""
        lam = self.wavelength_nm * 1e-6
        w, m = self.opd_mm, self.inside
        along_x = np.abs(np.diff(w, axis=1))[m[:, 1:] & m[:, :-1]]
        along_y = np.abs(np.diff(w, axis=0))[m[1:, :] & m[:-1, :]]
        return float(max(along_x.max(initial=0.0), along_y.max(initial=0.0)) / lam)

    def check_sampling(self, strict: bool = True):
        """Aliasing check: the FFT PSF is unaliased when W changes by less than half a wave
        between neighbouring samples (phase Nyquist), i.e. when every ray lands inside the
        FFT window (+-lambda / (2 n' step) about the chief ray)."""
        s = self.max_step_waves()
        if s <= 0.5:
            return s
        need = int(math.ceil(self.samples * s / 0.5 * 1.1))
        msg = (f"field {self.field_deg:g} deg: the wavefront changes by {s:.2f} waves between neighbouring pupil samples "
               f"(at most 0.5 for an unaliased FFT PSF: rays land outside the PSF window); use at least "
               f"{need} pupil samples (--pupil-samples {need})")
        if strict:
            raise FieldError(msg)
        warnings.warn(msg, WavefrontWarning, stacklevel=2)
        return s
