"""3D views of an eye model with pyvista: surfaces, iris, retina, ray fans, retinal image, scene.

The pieces live beside this module: retinacl.viz_eye (the eye's meshes and the draped
retinal image), retinacl.viz_fans (aimed, traced ray fans as polylines) and
retinacl.viz_scene (the scene with the eye's pose). Here they are put in one plotter.
By default only the half x >= 0 of the eye is drawn (``sweep_deg=180``) and the camera
looks from -x with parallel projection, so the meridional plane x = 0 and its rays are
in full view, z (the light's way) running to the right.

``show_eye`` opens a window when a display exists and renders offscreen (VTK's EGL or
OSMesa) to a PNG otherwise or when ``screenshot`` is given; ``build_view`` builds the
plotter without showing it (tests).
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field

import numpy as np

from .eye import EyeModel, ModelError, load
from .status import Status
from .viz_eye import (IMAGE_OFFSET_MM, MAX_IMAGE_SIDE, Part, eye_parts, iris_mesh, iris_outer_radius,  # noqa: F401
                      retina_centre_z, retina_max_radius, retina_mesh, retinal_image_mesh, surface_mesh)
from .viz_fans import LEAD_IN_MM, PUPIL_FILL, Fan, fan_mesh, fan_stop_points, polyline_ends, trace_fan  # noqa: F401
from .viz_scene import (add_scene, eye_pose, fan_rays_into_scene, scene_camera, scene_mesh,  # noqa: F401
                        scene_world_from_eye)

# Colours: surfaces by tissue, fans by field (matplotlib's tab10, colour-blind friendlier than a rainbow).
TISSUE_COLOURS = {"cornea": "#8ecae6", "iris": "#8b5a2b", "lens": "#f4c430", "retina": "#e07a5f", "other": "#bbbbbb"}
FIELD_COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
                 "#bcbd22", "#17becf"]
OUTLINE_COLOURS = {"cornea": "#4a90b8", "iris": "#5c3a1a", "lens": "#b8900a", "retina": "#a04a30", "other": "#777777"}
VISUAL_AXIS_COLOUR = "#000000"   # the visual axis and the fovea
TISSUE_OPACITY = {"cornea": 0.35, "iris": 0.9, "lens": 0.45, "retina": 0.55, "other": 0.35}


# ------------------------------------------------------------------ view
@dataclass
class EyeView:
    """A 3D view of an eye: the pyvista plotter and the meshes of its parts, ray fans and retinal image."""
    model: EyeModel
    plotter: object
    parts: list
    fans: list
    retinal_image: object = None  # PolyData or None
    screenshot: str | None = None
    image: np.ndarray | None = None  # the rendered RGB image, when rendered offscreen
    info: dict = field(default_factory=dict)


def has_display() -> bool:
    """Whether an interactive window can open (pyvista.OFF_SCREEN forces no)."""
    import pyvista as pv

    if pv.OFF_SCREEN or os.environ.get("PYVISTA_OFF_SCREEN", "").lower() == "true":
        return False
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def _model(model_or_name, accommodation, pupil_mm) -> EyeModel:
    model = model_or_name if isinstance(model_or_name, EyeModel) else load(model_or_name)
    if accommodation is not None or pupil_mm is not None:
        model = model.configured(accommodation=accommodation, pupil_mm=pupil_mm)
    return model


def build_view(model_name_or_model, fields_deg=(0, 20, 40), pupil_mm=None, accommodation=None, rays=9,
               fan="meridional", engine="reference", scene=None, world_from_eye=None, retinal_image=None,
               pixel_to_retina=None, off_screen=True, window_size=(1200, 800), sweep_deg=180.0, labels=True,
               scene_rays=False, camera="side"):
    """Build the plotter (not shown): eye parts, fans, chief rays, retina markers, legend,
    optional draped retinal image and, in a second viewport, the scene (y up) with the eye
    at its pose and, with scene_rays, the fans continued into the scene to their first hit.
    camera: "side" (from -x: the vertical meridian, y up; fields above the axis) or "top"
    (from +y: the horizontal meridian, where a nasal decentration, a visual axis or a tilt
    about y shows; the eye cut open along y = 0, fields (h, 0) to the right, "meridional"
    fans in the x-z plane). The fovea and the visual axis are drawn where the model has one."""
    import pyvista as pv

    model = _model(model_name_or_model, accommodation, pupil_mm)
    plotter = pv.Plotter(off_screen=off_screen, window_size=list(window_size), shape=(1, 2) if scene is not None else (1, 1))
    plotter.set_background("white")
    if camera not in ("side", "top"):
        raise ValueError(f"camera {camera!r}: choose 'side' or 'top'")
    parts = eye_parts(model, sweep_deg, centre_deg=0.0 if camera == "side" else -90.0)
    for p in parts:
        plotter.add_mesh(p.mesh, color=TISSUE_COLOURS[p.kind], opacity=TISSUE_OPACITY[p.kind], smooth_shading=True,
                         name=p.name)
        # rim and cut edges: the meridional section stays readable edge-on (the iris is a plane)
        plotter.add_mesh(p.mesh.extract_feature_edges(boundary_edges=True, feature_edges=False, manifold_edges=False),
                         color=OUTLINE_COLOURS[p.kind], line_width=2.5 if p.kind == "iris" else 1.5,
                         name=f"{p.name} outline")
    if labels:
        plotter.add_point_labels(np.array([p.label_point for p in parts]), [p.name for p in parts], font_size=11,
                                 point_size=1, shape_opacity=0.5, always_visible=True, text_color="black",
                                 shape_color="white")
    fans, legend = [], []
    if rays and len(fields_deg):
        for k, f in enumerate(fields_deg):
            if camera == "top":     # horizontal fields; their meridional plane is x-z
                swap = {"meridional": "sagittal", "sagittal": "meridional"}.get(fan, fan)
                fan_k = trace_fan(model, (float(f), 0.0), rays, swap, engine)
            else:
                fan_k = trace_fan(model, f, rays, fan, engine)
            fan_k.mesh = fan_mesh(fan_k)
            colour = FIELD_COLOURS[k % len(FIELD_COLOURS)]
            if fan_k.mesh.n_points:
                plotter.add_mesh(fan_k.mesh, color=colour, line_width=1.5, name=f"fan {f:g}")
            chief = fan_k.paths[fan_k.chief]
            if fan_k.converged[fan_k.chief]:
                plotter.add_mesh(pv.lines_from_points(chief), color=colour, line_width=4, name=f"chief {f:g}")
            ok = fan_k.ok
            if ok.any():
                plotter.add_mesh(pv.PolyData(fan_k.hits[ok]), color=colour, point_size=9,
                                 render_points_as_spheres=True, name=f"hits {f:g}")
            legend.append([f"{f:g} deg ({int(ok.sum())}/{len(ok)} rays)", colour])
            fans.append(fan_k)
    if model.visual_axis_deg is not None:       # the fovea and the visual axis (its chief ray)
        from .spots import fovea as fovea_of

        va = trace_fan(model, tuple(model.visual_axis_deg), 1, "meridional")
        if va.converged[0]:
            plotter.add_mesh(pv.lines_from_points(va.paths[0]), color=VISUAL_AXIS_COLOUR, line_width=3,
                             name="visual axis")
        plotter.add_mesh(pv.PolyData(fovea_of(model)[None]), color=VISUAL_AXIS_COLOUR, point_size=14,
                         render_points_as_spheres=True, name="fovea")
        legend.append([f"visual axis ({model.visual_axis_deg[0]:g}, {model.visual_axis_deg[1]:g}) deg, fovea",
                       VISUAL_AXIS_COLOUR])
    image_mesh = None
    if retinal_image is not None:
        if pixel_to_retina is None:
            raise ValueError("retinal_image needs pixel_to_retina (a callable (u, v) -> (x, y, z) mm or an (H, W, 3) array)")
        image_mesh = retinal_image_mesh(model, retinal_image, pixel_to_retina, sweep_deg)
        plotter.add_mesh(image_mesh, scalars="rgb", rgb=True, name="retinal image")
    if legend:
        plotter.add_legend(legend, bcolor="white", size=(0.15, 0.028 * len(legend) + 0.01), loc="lower left",
                           face="line")
    plotter.add_text(f"{model.name}\n{fan} fans, pupil {2 * model.stop.semi_diameter_mm:g} mm, "
                     f"accommodation {model.accommodation_D:g} D, {engine}", font_size=9, color="black")
    if retinal_image is None and camera == "top":
        # from above: camera on +y, +x (nasal in Liou-Brennan's file) up, z (light from the left) to the right
        plotter.camera_position = [(0.0, 80.0, 10.0), (0.0, 0.0, 10.0), (1.0, 0.0, 0.0)]
        plotter.enable_parallel_projection()
    elif retinal_image is None:
        # side view: camera on -x, y up, so z (light from the left) runs to the right
        plotter.camera_position = [(-80.0, 0.0, 10.0), (0.0, 0.0, 10.0), (0.0, 1.0, 0.0)]
        plotter.enable_parallel_projection()  # a ray diagram: the meridional plane without perspective
    else:
        # a draped image faces the lens: look at the retina from in front of the eye, obliquely
        plotter.camera_position = [(-45.0, 12.0, -25.0), (0.0, 0.0, model.retina_z - 4.0), (0.0, 1.0, 0.0)]
    plotter.reset_camera()
    plotter.camera.zoom(1.15)
    if scene is not None:
        plotter.subplot(0, 1)
        plotter.set_background("white")
        scene_drawn = add_scene(plotter, scene, world_from_eye, fans if scene_rays else (), FIELD_COLOURS[:len(fans)])
        plotter.subplot(0, 0)
    info = {"kernel_error_mm": {f.field_deg: f.kernel_error_mm for f in fans} if engine == "opencl" else None}
    if scene is not None:
        info["scene"] = scene_drawn
    return EyeView(model, plotter, parts, fans, image_mesh, info=info)


def show_eye(model_name_or_model, fields_deg=(0, 20, 40), pupil_mm=None, accommodation=None, rays=9,
             fan="meridional", engine="reference", scene=None, screenshot=None, retinal_image=None,
             pixel_to_retina=None, world_from_eye=None, window_size=(1200, 800), sweep_deg=180.0,
             scene_rays=False, camera="side") -> EyeView:
    """Show the eye with ray fans: a window when a display exists and no `screenshot` is
    asked for; otherwise render offscreen to `screenshot` (default MODEL_view.png, and say so)."""
    interactive = screenshot is None and has_display()
    view = build_view(model_name_or_model, fields_deg, pupil_mm, accommodation, rays, fan, engine, scene,
                      world_from_eye, retinal_image, pixel_to_retina, off_screen=not interactive,
                      window_size=window_size, sweep_deg=sweep_deg, scene_rays=scene_rays, camera=camera)
    if interactive:
        view.plotter.show()
        return view
    if screenshot is None:
        screenshot = f"{view.model.key}_view.png"
        print(f"retinacl view: no display; rendering offscreen to {screenshot}", file=sys.stderr)
    view.image = view.plotter.screenshot(str(screenshot), return_img=True)
    view.screenshot = str(screenshot)
    view.plotter.close()
    return view
