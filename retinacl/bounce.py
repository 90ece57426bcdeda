"""Interreflection: the light that reached a Lambertian surface from other surfaces (host
twin of the sampling in kernels/bounce.cl, and the rule that switches it on).

The kernel's path tracing is documented in kernels/bounce.cl; its known answers are in
tests/test_interreflection.py (the inside of a closed emitting sphere of albedo rho:
Le / (1 - rho) with every bounce, truncated geometric sums with a depth cap; a sphere of
two caps, whose exchange is exact because every point of a sphere sees every area
element of it with the same view factor dA / (4 pi R^2)).

The rule (:func:`interreflection_rule`): on when lit diffuse surfaces see each other:
the scene has light (a light, or an emitter) and two Lambertian faces (albedo > 0) that
face each other: each has a vertex strictly in front of the other's reflecting side (the
front, or either side when two-sided). That is necessary for light to go from one to the
other (it ignores occluders, so it can say "on" where every path is blocked), and it is
exact for the common cases: a flat chart, faces of one plane, the outside of a convex
object (all off), a room, a box seen from inside, objects on a floor (on). Scenes with
more Lambertian faces than MAX_RULE_FACES are not tested face by face: on, to be safe.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .sample import square_to_disc_concentric

DEFAULT_MAX_BOUNCES = 5
MAX_BOUNCES_LIMIT = 16
MAX_RULE_FACES = 4096


def cosine_direction(n, u) -> np.ndarray:
    """Cosine-weighted directions about unit normals n (..., 3) for uniforms u (..., 2):
    float64 twin of cosine_direction in kernels/bounce.cl (Duff et al. 2017 frame)."""
    n = np.asarray(n, dtype=np.float64)
    d = square_to_disc_concentric(u)
    z = np.sqrt(np.maximum(0.0, 1.0 - d[..., 0] ** 2 - d[..., 1] ** 2))
    sign = np.where(n[..., 2] >= 0.0, 1.0, -1.0)
    a = -1.0 / (sign + n[..., 2])
    b = n[..., 0] * n[..., 1] * a
    t1 = np.stack([1.0 + sign * n[..., 0] ** 2 * a, sign * b, -sign * n[..., 0]], -1)
    t2 = np.stack([b, sign + n[..., 1] ** 2 * a, -n[..., 1]], -1)
    w = d[..., :1] * t1 + d[..., 1:] * t2 + z[..., None] * n
    return w / np.linalg.norm(w, axis=-1, keepdims=True)


def check_max_bounces(max_bounces) -> int:
    if isinstance(max_bounces, bool) or not isinstance(max_bounces, (int, np.integer)) or \
            not 1 <= int(max_bounces) <= MAX_BOUNCES_LIMIT:
        raise ValueError(f"max_bounces {max_bounces!r} must be an integer from 1 to {MAX_BOUNCES_LIMIT}")
    return int(max_bounces)


@dataclass
class InterreflectionDecision:
    """The interreflection effect's verdict for a scene: on or off, and why."""
    on: bool
    reason: str


def _facing_pairs(scene, faces: np.ndarray) -> bool:
    """Whether some two of these faces each have a vertex strictly in front of the other's
    reflecting side (relative tolerance 1e-9 of the scene's size)."""
    v = scene.vertices[scene.faces[faces]]                      # (F, 3, 3)
    n = scene.face_normals[faces]                               # (F, 3)
    two = scene.material_two_sided[scene.face_material[faces]]  # (F,)
    off = np.einsum("fj,fj->f", n, v[:, 0])
    size = float(np.ptp(scene.vertices, axis=0).max()) or 1.0
    eps = 1e-9 * size
    F = len(faces)
    sees = np.zeros((F, F), bool)                               # sees[i, j]: a vertex of j in front of i
    for s in range(0, F, 128):
        d = np.einsum("ij,fkj->ifk", n[s:s + 128], v) - off[s:s + 128, None, None]   # (b, F, 3)
        front = np.any(d > eps, axis=2)
        back = np.any(d < -eps, axis=2)
        sees[s:s + 128] = front | (two[s:s + 128, None] & back)
    np.fill_diagonal(sees, False)
    return bool(np.any(sees & sees.T))


def interreflection_rule(scene, forced=None) -> InterreflectionDecision:
    """On when lit Lambertian surfaces face each other (module docstring); forced True/False wins."""
    if forced is True:
        return InterreflectionDecision(True, "forced on")
    if forced is False:
        return InterreflectionDecision(False, "forced off")
    if scene is None or len(scene.faces) == 0:
        return InterreflectionDecision(False, "off: no surfaces")
    lit = len(scene.lights) > 0 or len(scene.emissive_faces) > 0
    if not lit:
        return InterreflectionDecision(False, "off: nothing lights the surfaces")
    diffuse = np.flatnonzero(np.any(scene.material_albedo[scene.face_material] > 0, axis=1))
    if len(diffuse) < 2:
        return InterreflectionDecision(False, "off: fewer than two Lambertian faces")
    if len(diffuse) > MAX_RULE_FACES:
        return InterreflectionDecision(True, f"on: {len(diffuse)} Lambertian faces, more than the rule tests "
                                             f"({MAX_RULE_FACES}); on to be safe")
    if _facing_pairs(scene, diffuse):
        return InterreflectionDecision(True, "on: lit Lambertian surfaces face each other")
    return InterreflectionDecision(False, "off: no two Lambertian faces face each other")
