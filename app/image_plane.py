"""The one screen <-> image mapping of every 2-D view (app panels and annotator).

An image is shown as it is on disk: row 0 at the top, column 0 at the left. viser draws an image
on a plane whose texture has row 0 at the plane's local -y (the camera convention: x right, y down),
while our 2-D views look down -z with +y up. Every image plane is therefore turned half a turn about
x (``PLANE_WXYZ``): local -y becomes world +y, so row 0 is at the top.

Pixel coordinates are continuous (col, row) with integer values at pixel centres (OpenCV's
convention): pixel (c, r) spans c - 0.5 .. c + 0.5, so ``round`` gives the pixel a point falls in.
A click arrives as a ray, a drag as a point on a camera-facing plane; both are intersected with the
image plane, so the mapping holds for any image size, viewport size, zoom or pan.
"""

from __future__ import annotations

import hashlib
import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import viser

PLANE_WXYZ = (0.0, 1.0, 0.0, 0.0)  # half a turn about x: texture row 0 at world +y (the top)


@dataclass(frozen=True)
class ImagePlane:
    """An (h, w) image drawn in the z = 0 plane, centred at ``center``, ``width`` world units wide."""

    center: tuple[float, float]
    width: float
    shape: tuple[int, int]  # (h, w) pixels

    @property
    def height(self) -> float:
        return self.width * self.shape[0] / self.shape[1]

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(left, right, bottom, top) in world units."""
        cx, cy = self.center
        return cx - self.width / 2, cx + self.width / 2, cy - self.height / 2, cy + self.height / 2

    def world_from_pixel(self, u: float, v: float, z: float = 0.0) -> tuple[float, float, float]:
        left, _, _, top = self.bounds
        h, w = self.shape
        return (left + (u + 0.5) / w * self.width, top - (v + 0.5) / h * self.height, z)

    def pixel_from_world(self, point, clip: bool = False) -> tuple[float, float] | None:
        """World point in the plane -> (col, row); None outside the image unless ``clip``."""
        left, _, _, top = self.bounds
        h, w = self.shape
        u = (point[0] - left) / self.width * w - 0.5
        v = (top - point[1]) / self.height * h - 0.5
        if clip:
            return float(np.clip(u, -0.5, w - 0.5001)), float(np.clip(v, -0.5, h - 0.5001))
        return (float(u), float(v)) if -0.5 <= u < w - 0.5 and -0.5 <= v < h - 0.5 else None

    def pixel_from_ray(self, origin, direction, clip: bool = False) -> tuple[float, float] | None:
        """Intersect a ray (a click) with the z = 0 plane."""
        o, d = np.asarray(origin, float), np.asarray(direction, float)
        if abs(d[2]) < 1e-12:
            return None
        t = -o[2] / d[2]
        if t < 0:
            return None
        return self.pixel_from_world(o + t * d, clip)

    def pixel_from_view_point(self, camera_position, point, clip: bool = False) -> tuple[float, float] | None:
        """A drag reports the pointer on a camera-facing plane through the grab point; the pointer's
        ray runs from the camera through that point, which lands on the image wherever the camera is."""
        p = np.asarray(point, float)
        if abs(p[2]) < 1e-6:  # a straight-on view: the drag plane is the image plane, no camera needed
            return self.pixel_from_world(p, clip)
        o = np.asarray(camera_position, float)
        return self.pixel_from_ray(o, p - o, clip)

    def show(self, scene: viser.SceneApi, name: str, image: np.ndarray, *, z: float = 0.0,
             jpeg_quality: int | None = 85, visible: bool = True, resend: bool = True) -> viser.ImageHandle:
        """Draw ``image`` (h, w, 3 uint8, as on disk) on this plane. resend False: where this plane
        drew these very pixels under ``name`` last and nothing has replaced the name since
        (``forget``), nothing is sent: the browser decodes and uploads no texture it already shows."""
        sent = _sent(scene)
        key = None if resend else (self.center, self.width, self.shape, z, jpeg_quality, visible, _digest(image))
        if key is not None and name in sent and sent[name][0] == key:
            return sent[name][1]
        fmt = "png" if jpeg_quality is None else "jpeg"
        handle = scene.add_image(name, image, self.width, self.height, format=fmt, jpeg_quality=jpeg_quality,
                                 wxyz=PLANE_WXYZ, position=(*self.center, z), visible=visible)
        if key is None:  # the caller may change this node's image itself: what it shows is not known here
            sent.pop(name, None)
        else:
            sent[name] = (key, handle)
        return handle


def _digest(image: np.ndarray) -> str:
    a = np.ascontiguousarray(image)
    return hashlib.blake2b(a.data, digest_size=16).hexdigest() + repr((a.shape, a.dtype.str))


def _sent(scene: viser.SceneApi) -> dict[str, tuple[tuple, viser.ImageHandle]]:
    """What ``ImagePlane.show`` last drew under each name of this scene (one client's)."""
    if not hasattr(scene, "_instr_images_sent"):
        scene._instr_images_sent = {}
    return scene._instr_images_sent


def forget(scene: viser.SceneApi, prefix: str = "/") -> None:
    """The names under ``prefix`` were replaced (a frame, a parent node): the next ``show`` sends them."""
    sent = _sent(scene)
    for name in [n for n in sent if n == prefix or n.startswith(prefix.rstrip("/") + "/")]:
        del sent[name]


CONTROL_PANEL_PX = 340  # viser's floating control panel covers this much of the canvas on the right


def _canvas(client: viser.ClientHandle) -> tuple[float, int, int]:
    """(vertical fov, width, height) as the browser last reported them, or defaults before it has."""
    cam = client.camera
    if not _reported(client):
        return (float(cam.fov) if cam.update_timestamp else np.deg2rad(75.0)), 1200, 800
    return float(cam.fov), int(cam.image_width), int(cam.image_height)


def _reported(client: viser.ClientHandle) -> bool:
    """Whether the browser has told us its camera and canvas size yet."""
    cam = client.camera
    return cam.update_timestamp != 0.0 and cam.image_height > 0


def _render_scale(client: viser.ClientHandle, w_px: int, h_px: int) -> float:
    """The canvas's render pixels per pixel of its largest size seen at this aspect ratio: viser lowers
    its render resolution to as little as 75% while frames come slowly (seen: 1400x860 -> 1225x752
    after Next), and the control panel keeps its size on the page, so its reserve shrinks with it. A
    change of aspect ratio (the window resized) starts over."""
    full = getattr(client, "_instr_full_canvas", None)
    aspect = w_px / max(h_px, 1)
    if full is None or abs(full[0] / full[1] - aspect) > 0.01 * aspect or w_px > full[0] or w_px < 0.74 * full[0]:
        client._instr_full_canvas = full = (w_px, max(h_px, 1))
    return w_px / full[0]


def fit_camera(client: viser.ClientHandle, bounds: tuple[float, float, float, float], fov_deg: float | None = None,
               reserve_right_px: int = CONTROL_PANEL_PX, margin: float = 1.04,
               ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Camera (position, look_at) looking straight down -z so that ``bounds`` (left, right, bottom, top)
    fill the canvas left of ``reserve_right_px`` (the floating control panel). fov_deg: the field the
    aim sets (a report can still carry the browser's previous one: a fit from it came out 6% too
    close on a page's first frame, and the grid shrank on the next); None: the reported field."""
    fov, w_px, h_px = _canvas(client)
    if fov_deg is not None:
        fov = float(np.deg2rad(fov_deg))
    left, right, bottom, top = bounds
    reserve = min(reserve_right_px * _render_scale(client, w_px, h_px), int(w_px * 0.45))
    usable = max(w_px - reserve, 100)
    tan = np.tan(fov / 2)
    dist = margin * max((top - bottom) / 2 / tan, (right - left) / 2 / (tan * usable / h_px))
    world_per_px = 2 * dist * tan / h_px
    cx = (left + right) / 2 + reserve / 2 * world_per_px  # the content centred in the usable part
    cy = (bottom + top) / 2
    return (cx, cy, dist), (cx, cy, 0.0)


# Aims run on GUI callback threads and on the camera-report thread: one lock, so that the last camera
# message sent is always computed from the latest requested view (a re-aim on a report that read the
# previous frame's view and sent it after the new frame's aim left the layout framed for the old one).
_AIM_LOCK = threading.RLock()


# How many camera reports an aim waits for one that shows the aimed view, re-applying it each time,
# and when (seconds after it) it is applied again in any case.
AIM_RETRIES = 8
AIM_LATE_S = (0.5, 1.5)


def _shows(cam, target: tuple[np.ndarray, np.ndarray]) -> bool:
    """Whether a reported camera is the aimed (position, look_at), to 0.5% of the viewing distance."""
    pos, look = target
    tol = 5e-3 * max(float(np.linalg.norm(pos - look)), 1e-6)
    return bool(np.linalg.norm(np.asarray(cam.position) - pos) <= tol
                and np.linalg.norm(np.asarray(cam.look_at) - look) <= tol)


def aim_camera(client: viser.ClientHandle, view: Callable[[], tuple[tuple, tuple]], fov_deg: float | None = None,
               up: tuple[float, float, float] = (0.0, 1.0, 0.0)) -> None:
    """Point the viewer's camera at ``view()`` (position, look_at) with ``up`` up, and keep re-applying it
    on the browser's camera reports until one shows it (at most ``AIM_RETRIES``): a freshly
    connected client can overwrite an earlier setting with its own initial view even after it has
    reported a camera (seen: the annotated frame left at the top of the canvas, 1 open in 3, and
    drags meant for it orbiting the camera), and its canvas size is known only from a report."""

    def apply() -> None:  # callers hold _AIM_LOCK
        view_fn, fov, up_dir = client._instr_view
        with client.atomic():
            client.camera.up_direction = up_dir
            if fov is not None:
                client.camera.fov = float(np.deg2rad(fov))
            position, look_at = view_fn()
            # viser sends a camera setting only when it differs from its copy of the browser's
            # camera, and a browser that replaced the aim with its initial view without reporting
            # leaves that copy at the aim: a step off the target first makes both settings go out.
            step = 1e-3 * max(float(np.linalg.norm(np.subtract(position, look_at))), 1e-3)
            client.camera.position = np.asarray(position, float) + (0.0, 0.0, step)
            client.camera.position = position
            client.camera.look_at = look_at
        client._instr_target = (np.asarray(position, float), np.asarray(look_at, float))

    def reaim(view_fn) -> None:  # a late re-aim, unless a newer aim has replaced this one
        with _AIM_LOCK:
            if client._instr_view[0] is view_fn:
                apply()

    with _AIM_LOCK:
        client._instr_view = (view, fov_deg, tuple(float(x) for x in up))
        apply()
        client._instr_pending = AIM_RETRIES
    for delay in AIM_LATE_S:  # the browser's own initial view can land after the aim without a report
        timer = threading.Timer(delay, reaim, (view,))
        timer.daemon = True
        timer.start()
        hook = not getattr(client, "_instr_camera_hooked", False)
        client._instr_camera_hooked = True
    if hook:

        @client.camera.on_update
        def _(cam) -> None:
            # Until a report with the canvas size shows the aimed view, each report re-aims (the view
            # is recomputed, so the first report with the size also corrects a fit made without it).
            # Afterwards only a report whose up direction is not the aimed one does (the client turned
            # its camera with a change of up direction; orbiting never changes it).
            with _AIM_LOCK:
                tilted = not np.allclose(cam.up_direction, client._instr_view[2], atol=1e-3)
                pending = getattr(client, "_instr_pending", 0)
                if pending > 0 and _reported(client):
                    if _shows(cam, client._instr_target) and not tilted:
                        client._instr_pending = 0
                        return
                    client._instr_pending = pending - 1
                    apply()
                elif tilted:
                    apply()


def screen_from_world(client: viser.ClientHandle, point) -> tuple[float, float]:
    """Project a world point to canvas pixels (x right, y down) with the client's reported camera:
    what the browser shows, for tests and screenshots."""
    cam = client.camera
    pos, look = np.asarray(cam.position, float), np.asarray(cam.look_at, float)
    up = np.asarray(cam.up_direction, float)
    fwd = (look - pos) / np.linalg.norm(look - pos)
    right = np.cross(fwd, up)
    right /= np.linalg.norm(right)
    true_up = np.cross(right, fwd)
    rel = np.asarray(point, float) - pos
    z = rel @ fwd
    f = cam.image_height / 2 / np.tan(cam.fov / 2)
    return (cam.image_width / 2 + f * (rel @ right) / z, cam.image_height / 2 - f * (rel @ true_up) / z)


def page_from_world(client: viser.ClientHandle, point, canvas_box: dict) -> tuple[float, float]:
    """Page (CSS px) coordinates of a world point, for a pointer: ``screen_from_world``'s canvas
    pixels scaled from the reported canvas size, which viser's adaptive resolution makes smaller than
    the page's while rendering is slow (seen: 1050x700 for a 1200x800 canvas), to ``canvas_box``
    (Playwright's bounding box: x, y, width, height)."""
    x, y = screen_from_world(client, point)
    k = canvas_box["width"] / max(client.camera.image_width, 1)
    return canvas_box["x"] + k * x, canvas_box["y"] + k * y
