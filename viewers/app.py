"""The interactive viewer: the scene and its weather layers in 3D, live controls, and the frame
geoweather itself renders for the current viewpoint, side by side.

Left: the scene mesh in its face colours, each layer's `preview(t)` items, the camera path as
frustums; media (fog, smog) tint everything by their own Beer–Lambert `attenuate` as seen from
the current eye. Right: the last frame from `render_frame` for the current view.

What a control touches is all it recomputes: a layer's slider rebuilds that layer and updates
its items' actors in place (same vertex count and faces: new points only); a medium's slider
retints the colours; the time slider re-asks `preview(t)` of the layers that have one. The ray
tracer for the frame is rebuilt only when a frame is asked for after a layer changed.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pyvista as pv

from geoweather.cameras import Camera
from geoweather.config import ConfigError
from geoweather.conventions import to_uint8_srgb
from geoweather.io.atomic import atomic_write_bytes
from geoweather.render.compositor import render_frame
from geoweather.render.frame import Frame
from geoweather.render.tracer import Tracer
from geoweather.scene import Scene

from .camera import camera_from_vtk, camera_to_vtk, frustum_lines
from .meshes import (
    background_colors,
    face_centroids,
    item_polydata,
    polyline,
    scene_face_albedo,
    scene_face_radiance,
    tinted,
    triangles_polydata,
)
from .preview import Control, PreviewContext, PreviewItem, has_preview, preview_controls, preview_items

PATH_COLOR = (1.0, 0.75, 0.1)
CURRENT_CAMERA_COLOR = (1.0, 0.2, 0.1)
KEY_RENDER = "g"
KEY_NEXT_CAMERA, KEY_PREV_CAMERA = "Right", "Left"
KEY_TOGGLE_PATH = "h"
KEY_SCENE_COLORS = "l"
SCENE_COLORS = ("albedo", "sunlit")
"""albedo: face albedo, shaded by VTK's lights. sunlit: each face's radiance under the scene's
sun and sky as geoweather shades it (shadows too), drawn unlit — media then tint it exactly as
the frame's camera segment does, so the raster view reads like a flat-shaded final frame."""
LIT = dict(ambient=0.3, diffuse=0.7, specular=0.0)
"""Material of lit actors under the headlight: a face seen edge-on keeps 30 % of its colour."""
TIME_SPAN_MIN_S = 10.0
"""The time slider spans at least this much scene time (rain keeps falling past the path)."""


@dataclass(frozen=True)
class ViewOptions:
    """How the viewer looks; times follow `simulate` (path camera i is at t0 + i / fps)."""

    window_size: tuple[int, int] = (1280, 480)
    """Whole window (W, H) pixels; with the frame panel, the 3D view is its left half."""
    frame_panel: bool = True
    """Show geoweather's rendered frame to the right of the 3D view."""
    render_height_px: int = 180
    """Height of the frame rendered for the current view (width follows the view's aspect)."""
    off_screen: bool = False
    show_path: bool = True
    """Draw the camera path's frustums."""
    show_legend: bool = True
    scene_colors: str = "albedo"
    """One of SCENE_COLORS."""
    point_size_px: float = 3.0
    fps: float = 24.0
    t0: float = 0.0

    def __post_init__(self) -> None:
        w, h = self.window_size
        if int(w) <= 0 or int(h) <= 0:
            raise ConfigError(f"view.window_size: must be positive, got {w}x{h}")
        if int(self.render_height_px) <= 0:
            raise ConfigError(f"view.render_height_px: must be > 0, got {self.render_height_px}")
        if self.scene_colors not in SCENE_COLORS:
            raise ConfigError(f"view.scene_colors: one of {', '.join(SCENE_COLORS)}, got {self.scene_colors!r}")
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise ConfigError(f"view.fps: must be finite and > 0, got {self.fps}")


@dataclass
class ItemActor:
    """A preview item on screen: the item drawn last, its VTK data (points edited in place)."""

    item: PreviewItem
    mesh: pv.PolyData
    actor: Any


class Viewer:
    """scene: a Scene; layers: prepared WeatherLayers (as `geoweather.api.prepare` returns);
    cameras: the camera path; tracer: one already built over exactly these layers, if any."""

    def __init__(self, scene: Scene, layers: Sequence = (), *, cameras: Sequence[Camera] = (), seed: int = 0,
                 tracer: Tracer | None = None, options: ViewOptions = ViewOptions()):
        self.scene = scene
        self.layers = list(layers)
        self.cameras = list(cameras)
        self.seed = int(seed)
        self.options = options
        self.t = float(options.t0)
        self.frame: Frame | None = None
        self.frame_camera: Camera | None = None
        self.camera_index: int | None = None
        self._tracer = tracer if tracer is not None and list(tracer.layers) == self.layers else None
        self._controls = [self._controls_of(layer) for layer in self.layers]
        self._items: dict[tuple[int, str], ItemActor] = {}
        self._eye_tinted: np.ndarray | None = None
        self._tinted_with_media = False

        self.plotter = pv.Plotter(shape=(1, 2) if options.frame_panel else (1, 1), off_screen=options.off_screen,
                                  window_size=tuple(int(x) for x in options.window_size), border=False,
                                  lighting="none")
        # One white headlight: colours keep their hue, and ambient + diffuse <= 1 keeps a lit
        # face at or below its colour (pyvista's light kit tints, and its sum saturates fog).
        self.plotter.add_light(pv.Light(light_type="headlight", intensity=1.0))
        self.view = self.plotter.renderers[0]
        self.frame_renderer = self.plotter.renderers[1] if options.frame_panel else None
        self.plotter.subplot(0, 0)
        self._face_colors: dict[str, np.ndarray] = {}  # linear, per SCENE_COLORS mode, made on first use
        self.scene_colors = options.scene_colors
        self._centroids = face_centroids(scene.vertices, scene.faces) if scene.n_faces else np.zeros((0, 3), np.float32)
        self.scene_mesh: pv.PolyData | None = None
        self.scene_actor = None
        if scene.n_faces:
            self.scene_mesh = triangles_polydata(scene.vertices, scene.faces)
            self.scene_mesh.cell_data["rgb"] = tinted(self.face_colors(), self._centroids, np.zeros(3), [])
            self.scene_actor = self.plotter.add_mesh(self.scene_mesh, scalars="rgb", rgb=True, preference="cell",
                                                     show_scalar_bar=False, name="scene",
                                                     lighting=self.scene_colors == "albedo", **LIT)
        self.path_actor = self._add_path()
        for i in range(len(self.layers)):
            self._refresh_items(i)
        self.view_overview()
        if self.frame_renderer is not None:
            self.plotter.subplot(0, 1)
            self.plotter.add_text(f"press {KEY_RENDER} (or the button) to render this view with geoweather",
                                  font_size=8, name="frame_text")
            self.plotter.subplot(0, 0)
        self._image_actor = None
        self._legend()

    # --- state ---------------------------------------------------------------------------------
    def _controls_of(self, layer) -> dict[str, Control]:
        return {c.name: c for c in preview_controls(layer, scene=self.scene, cameras=self.cameras, seed=self.seed)}

    def controls(self, layer_index: int) -> dict[str, Control]:
        """name -> Control of layer `layer_index` (after its latest rebuild)."""
        return dict(self._controls[layer_index])

    def face_colors(self) -> np.ndarray:
        """(F, 3) linear colours of the scene faces in the current `scene_colors` mode."""
        if self.scene_colors not in self._face_colors:
            make = scene_face_albedo if self.scene_colors == "albedo" else scene_face_radiance
            self._face_colors[self.scene_colors] = make(self.scene)
        return self._face_colors[self.scene_colors]

    def set_scene_colors(self, mode: str) -> None:
        """Switch the scene mesh between its albedo (lit by VTK) and its sunlit radiance (unlit)."""
        if mode not in SCENE_COLORS:
            raise ConfigError(f"viewer: scene colours are one of {', '.join(SCENE_COLORS)}, got {mode!r}")
        self.scene_colors = mode
        if self.scene_mesh is not None:
            self.scene_actor.prop.lighting = mode == "albedo"
            self.scene_mesh.cell_data["rgb"] = tinted(self.face_colors(), self._centroids, self.eye, self.media)

    @property
    def media(self) -> list:
        return [layer.medium for layer in self.layers if getattr(layer, "medium", None) is not None]

    @property
    def tracer(self) -> Tracer:
        """The renderer's view of the current layers; rebuilt only after a layer changed."""
        if self._tracer is None:
            self._tracer = Tracer(self.scene, self.layers)
        return self._tracer

    @property
    def viewport_size(self) -> tuple[int, int]:
        """(W, H) pixels of the 3D view."""
        w, h = self.view.GetSize()
        return int(w), int(h)

    @property
    def eye(self) -> np.ndarray:
        return np.asarray(self.view.camera.position, np.float32)

    # --- controls --------------------------------------------------------------------------------
    def set_control(self, layer_index: int, name: str, value: float) -> None:
        """Slider callback: rebuild layer `layer_index` with `name` = value; update what it owns."""
        ctrl = self._controls[layer_index][name]
        value = float(np.clip(value, ctrl.lo, ctrl.hi))
        old = self.layers[layer_index]
        new = ctrl.rebuild(value)
        self.layers[layer_index] = new
        self._tracer = None
        # the new layer's controls, keeping any it no longer declares (their rebuild still works)
        self._controls[layer_index] = {**self._controls[layer_index], **self._controls_of(new)}
        self._refresh_items(layer_index)
        if getattr(old, "medium", None) is not None or getattr(new, "medium", None) is not None:
            self.retint()
        self._legend()  # the rebuilt layer may show other items

    def set_time(self, t: float) -> None:
        """Time-slider callback: re-ask `preview(t)` of every layer that has one."""
        self.t = float(t)
        for i, layer in enumerate(self.layers):
            if has_preview(layer):
                self._refresh_items(i)

    # --- preview items -------------------------------------------------------------------------
    def item_actor(self, layer_index: int, name: str) -> ItemActor:
        return self._items[(layer_index, name)]

    def items_of(self, layer_index: int) -> dict[str, ItemActor]:
        return {n: a for (i, n), a in self._items.items() if i == layer_index}

    def _refresh_items(self, i: int) -> None:
        ctx = PreviewContext(self.scene, tuple(self.cameras), self.seed, self.options.fps, self.options.t0)
        items = {it.name: it for it in preview_items(self.layers[i], self.t, context=ctx)}
        for name in [n for (k, n) in self._items if k == i and n not in items]:
            self.plotter.remove_actor(self._items.pop((i, name)).actor, render=False)
        eye, media = self.eye, self.media
        for name, item in items.items():
            ia = self._items.get((i, name))
            if ia is not None and _same_topology(ia.item, item):
                ia.mesh.points = item.vertices  # the same mesh moved: no new actor, no new cells
                ia.mesh.point_data["rgb"] = self._item_colors(item, eye, media)
                if ia.item.opacity != item.opacity:
                    ia.actor.prop.opacity = item.opacity
                ia.item = item
                continue
            if ia is not None:
                self.plotter.remove_actor(ia.actor, render=False)
            self._items[(i, name)] = self._add_item(i, item, eye, media)

    def _add_item(self, i: int, item: PreviewItem, eye, media) -> ItemActor:
        mesh = item_polydata(item)
        mesh.point_data["rgb"] = self._item_colors(item, eye, media)
        self.plotter.subplot(0, 0)
        kw = dict(style="points", point_size=self.options.point_size_px) if item.kind == "points" else {}
        actor = self.plotter.add_mesh(mesh, scalars="rgb", rgb=True, opacity=item.opacity, show_scalar_bar=False,
                                      name=f"layer{i}:{item.name}", reset_camera=False, render=False, **LIT, **kw)
        return ItemActor(item, mesh, actor)

    @staticmethod
    def _item_colors(item: PreviewItem, eye, media) -> np.ndarray:
        color = item.color if item.per_vertex_color else np.broadcast_to(item.color, item.vertices.shape)
        return tinted(color, item.vertices, eye, media)

    # --- media tint ----------------------------------------------------------------------------
    def retint(self) -> None:
        """Colours of everything seen from the current eye through the current media."""
        eye, media = self.eye, self.media
        if media or self._tinted_with_media:  # untinted colours depend on nothing: keep them
            if self.scene_mesh is not None:
                self.scene_mesh.cell_data["rgb"] = tinted(self.face_colors(), self._centroids, eye, media)
            for ia in self._items.values():
                ia.mesh.point_data["rgb"] = self._item_colors(ia.item, eye, media)
            self._tinted_with_media = bool(media)
        bottom, top = background_colors(self.scene, eye, media)
        self.view.set_background(bottom, top=top)
        self._eye_tinted = eye.copy()

    def _retint_if_moved(self, *_) -> None:
        if self.media and (self._eye_tinted is None or not np.array_equal(self._eye_tinted, self.eye)):
            self.retint()

    # --- camera --------------------------------------------------------------------------------
    def view_camera(self, cam: Camera) -> None:
        """Make the 3D view show exactly what `cam` sees (intrinsics scaled to the viewport)."""
        lo, hi = self.scene.bounds
        focal = max(float(np.linalg.norm(hi - lo)) * 0.1, 1.0)
        camera_to_vtk(cam, self.view.camera, self.viewport_size, focal_distance_m=focal)
        self.view.camera_set = True  # else pyvista resets the camera on the first render
        self.view.ResetCameraClippingRange()
        self.retint()

    def view_path_camera(self, index: int) -> None:
        """Look through path camera `index` at its time t0 + index / fps, as `simulate` renders it."""
        if not self.cameras:
            raise ConfigError("viewer: this scene has no camera path")
        if not 0 <= index < len(self.cameras):
            raise ConfigError(f"--camera-index: {index} outside the path's 0..{len(self.cameras) - 1}")
        self.camera_index = int(index)
        self.view_camera(self.cameras[index])
        self.set_time(self.options.t0 + index / self.options.fps)
        self._color_path()

    def view_overview(self) -> None:
        """From above and behind the scene's corner, everything in view."""
        lo, hi = np.asarray(self.scene.bounds, np.float64)
        if self.path_actor is not None:  # the path is part of what there is to see
            origins = np.array([c.origin for c in self.cameras])
            lo, hi = np.minimum(lo, origins.min(0)), np.maximum(hi, origins.max(0))
        centre = 0.5 * (lo + hi)
        r = max(float(np.linalg.norm(hi - lo)) * 0.55, 2.0)
        eye = centre + r * np.array([-0.55, -0.75, 0.55])
        w, h = self.viewport_size
        self.view_camera(Camera.look_at(eye, centre, width=w, height=h, fov_y_deg=45.0, up=self.scene.up))

    def current_camera(self, *, height: int | None = None) -> Camera:
        """The 3D view as a geoweather Camera, `height` pixels high (width: the view's aspect)."""
        vw, vh = self.viewport_size
        h = int(height or vh)
        return camera_from_vtk(self.view.camera, (vw, vh), size=(max(1, round(h * vw / vh)), h))

    # --- the final frame -----------------------------------------------------------------------
    def render_current_view(self) -> Frame:
        """Render the current viewpoint with geoweather's compositor and show it beside the view."""
        cam = self.current_camera(height=self.options.render_height_px)
        t0 = time.perf_counter()
        frame = render_frame(self.tracer, cam, t=self.t, seed=self.seed, frame_index=self.camera_index or 0)
        ms = (time.perf_counter() - t0) * 1e3
        self.frame, self.frame_camera = frame, cam
        if self.frame_renderer is not None:
            self._show_frame(to_uint8_srgb(frame.rgb), f"geoweather {cam.width}x{cam.height}, t = {self.t:.2f} s, {ms:.0f} ms")
        return frame

    def _show_frame(self, rgb8: np.ndarray, caption: str) -> None:
        import vtk

        h, w = rgb8.shape[:2]
        img = pv.ImageData(dimensions=(w, h, 1))
        img.point_data["rgb"] = np.ascontiguousarray(rgb8[::-1]).reshape(-1, 3)  # VTK rows go up
        img.point_data.active_scalars_name = "rgb"
        if self._image_actor is None:
            self._image_actor = vtk.vtkImageActor()
            self.frame_renderer.AddActor(self._image_actor)
        self._image_actor.GetMapper().SetInputData(img)
        self.frame_image = img
        # Fit the image's pixel squares [-0.5, w - 0.5] x [-0.5, h - 0.5] to the panel.
        cam = self.frame_renderer.camera
        cam.SetParallelProjection(True)
        cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
        cam.SetFocalPoint(cx, cy, 0.0)
        cam.SetPosition(cx, cy, 10.0)
        cam.SetViewUp(0.0, 1.0, 0.0)
        pw, ph = self.frame_renderer.GetSize()
        cam.SetParallelScale(max(h / 2.0, (w / 2.0) * ph / max(pw, 1)))
        self.frame_renderer.camera_set = True
        self.frame_renderer.ResetCameraClippingRange()
        self.plotter.subplot(0, 1)
        self.plotter.add_text(caption, font_size=8, name="frame_text")
        self.plotter.subplot(0, 0)

    # --- decorations ---------------------------------------------------------------------------
    def _add_path(self):
        if not self.cameras or not self.options.show_path:
            return None
        pts, lines = frustum_lines(self.cameras, frustum_depth_m(self.cameras, self.scene.bounds))
        self.path_mesh = polyline(pts, lines)
        self.path_mesh.cell_data["rgb"] = np.tile(np.uint8(np.asarray(PATH_COLOR) * 255), (len(lines), 1))
        return self.plotter.add_mesh(self.path_mesh, scalars="rgb", rgb=True, preference="cell", line_width=1.5,
                                     show_scalar_bar=False, name="camera_path", lighting=False, render=False)

    def _color_path(self) -> None:
        if self.path_actor is None:
            return
        rgb = np.tile(np.uint8(np.asarray(PATH_COLOR) * 255), (8 * len(self.cameras), 1))
        if self.camera_index is not None:
            rgb[8 * self.camera_index: 8 * self.camera_index + 8] = np.uint8(np.asarray(CURRENT_CAMERA_COLOR) * 255)
        self.path_mesh.cell_data["rgb"] = rgb

    def toggle_path(self) -> None:
        if self.path_actor is not None:
            self.path_actor.SetVisibility(not self.path_actor.GetVisibility())

    def _legend(self) -> None:
        if not self.options.show_legend:
            return
        lines = [self.scene.name]
        for i, layer in enumerate(self.layers):
            items = ", ".join(self.items_of(i)) or "no preview items"
            medium = "; medium (tints the view)" if getattr(layer, "medium", None) is not None else ""
            lines.append(f"{getattr(layer, 'name', type(layer).__name__)}: {items}{medium}")
        self.plotter.subplot(0, 0)
        self.plotter.add_text("\n".join(lines), position="upper_right", font_size=7, name="legend")

    # --- output --------------------------------------------------------------------------------
    def screenshot(self) -> np.ndarray:
        """The whole window now, (H, W, 3) uint8 sRGB."""
        self._retint_if_moved()
        self.plotter.render()  # pyvista's screenshot grabs the last image without rendering again
        return np.asarray(self.plotter.screenshot(return_img=True))

    def save_screenshot(self, path: str | Path, *, overwrite: bool = False) -> np.ndarray:
        """Write the window as a PNG (atomically; an existing file only with overwrite)."""
        import cv2

        path = Path(path)
        if path.exists() and not overwrite:
            raise ConfigError(f"{path}: exists (use --overwrite to replace it)")
        img = self.screenshot()
        ok, enc = cv2.imencode(".png", np.ascontiguousarray(img[..., ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, 9])
        if not ok:
            raise OSError(f"{path}: PNG encoding failed")
        atomic_write_bytes(path, enc.tobytes())
        return img

    def close(self) -> None:
        self.plotter.close()

    # --- interactive ---------------------------------------------------------------------------
    def add_widgets(self) -> None:
        """Sliders (time, then every layer's controls), keys and the render button."""
        pl = self.plotter
        pl.subplot(0, 0)
        x0, x1 = 0.02, (0.22 if self.options.frame_panel else 0.35)
        slots = iter(0.92 - 0.11 * k for k in range(32))
        t_hi = self.options.t0 + max((len(self.cameras) - 1) / self.options.fps, TIME_SPAN_MIN_S)
        y = next(slots)
        pl.add_slider_widget(self._rendered(self.set_time), [self.options.t0, t_hi], value=self.t, title="t [s]",
                             pointa=(x0, y), pointb=(x1, y), style="modern", interaction_event="always",
                             title_height=0.02, fmt="%.2f")
        for i, layer in enumerate(self.layers):
            for name, ctrl in self._controls[i].items():
                y = next(slots)
                pl.add_slider_widget(self._rendered(lambda v, i=i, name=name: self.set_control(i, name, v)), [ctrl.lo, ctrl.hi],
                                     value=ctrl.value, title=f"{getattr(layer, 'name', i)}.{name}",
                                     pointa=(x0, y), pointb=(x1, y), style="modern", interaction_event="always",
                                     title_height=0.02, fmt="%.3g")
        pl.add_key_event(KEY_RENDER, self._rendered(self.render_current_view))
        pl.add_key_event(KEY_TOGGLE_PATH, self._rendered(self.toggle_path))
        pl.add_key_event(KEY_SCENE_COLORS, self._rendered(
            lambda: self.set_scene_colors(SCENE_COLORS[1 - SCENE_COLORS.index(self.scene_colors)])))
        pl.add_key_event(KEY_NEXT_CAMERA, self._rendered(lambda: self._step_camera(+1)))
        pl.add_key_event(KEY_PREV_CAMERA, self._rendered(lambda: self._step_camera(-1)))
        pl.add_checkbox_button_widget(self._rendered(lambda _on: self.render_current_view()), position=(10.0, 10.0), size=28,
                                      color_on="orange", color_off="orange")
        pl.add_text(f"render ({KEY_RENDER})", position=(44, 16), font_size=6, name="button_label")
        pl.add_text(f"{KEY_PREV_CAMERA}/{KEY_NEXT_CAMERA}: path camera  {KEY_TOGGLE_PATH}: path  "
                    f"{KEY_SCENE_COLORS}: albedo/sunlit", position="lower_right", font_size=6, name="help")
        pl.iren.add_observer("InteractionEvent", self._retint_if_moved)  # tint follows the eye
        pl.iren.add_observer("EndInteractionEvent", self._rendered(self._retint_if_moved))

    def _rendered(self, fn):
        """fn, then a redraw: state changes do not render by themselves (tests and scripts
        batch them); a widget's or key's change shows at once."""
        def call(value=None):  # keys call with nothing (pyvista requires defaults), widgets with a value
            try:
                fn() if value is None else fn(value)
            except ConfigError as e:  # e.g. rendering a parallel projection: say so, keep the window
                if self.frame_renderer is not None:
                    self.plotter.subplot(0, 1)
                    self.plotter.add_text(str(e), font_size=8, name="frame_text")
                    self.plotter.subplot(0, 0)
                print(f"geoweather view: {e}", file=sys.stderr)
            self.plotter.render()
        return call

    def _step_camera(self, step: int) -> None:
        if self.cameras:
            i = 0 if self.camera_index is None else (self.camera_index + step) % len(self.cameras)
            self.view_path_camera(i)

    def show(self) -> None:
        self.add_widgets()
        self.plotter.show()


def frustum_depth_m(cameras: Sequence[Camera], bounds: np.ndarray) -> float:
    """How deep to draw path frustums: 0.6 of the median step between cameras (neighbours do
    not overlap), kept within 0.5 %..3 % of the scene's diagonal (so a lone camera shows)."""
    lo, hi = np.asarray(bounds, np.float64)
    diag = max(float(np.linalg.norm(hi - lo)), 1.0)
    if len(cameras) < 2:
        return 0.02 * diag
    origins = np.array([c.origin for c in cameras])
    step = float(np.median(np.linalg.norm(np.diff(origins, axis=0), axis=1)))
    return float(np.clip(0.6 * step, 0.005 * diag, 0.03 * diag))


def _same_topology(a: PreviewItem, b: PreviewItem) -> bool:
    """Whether b can reuse a's VTK cells: same kind, vertex count and faces."""
    if a.kind != b.kind or len(a.vertices) != len(b.vertices):
        return False
    if a.faces is None or b.faces is None:
        return a.faces is None and b.faces is None
    return a.faces is b.faces or (a.faces.shape == b.faces.shape and np.array_equal(a.faces, b.faces))
