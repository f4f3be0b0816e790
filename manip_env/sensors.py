"""Cameras: image observation modes and the offscreen renderer behind them.

A :class:`CameraRig` renders the named cameras of one model at one size into preallocated arrays,
in a GL context of its own that is made once and reused every step. Its cost is set by the render
quality (:data:`QUALITIES`): on a CPU (Mesa's llvmpipe) MuJoCo's defaults, a 4096-pixel shadow map
and 4x multisampling, cost ~80 ms a frame whatever its size; observations use ``"fast"`` (no
shadow map, no multisampling, no reflections), a few ms at 84x84. ``PandaEnv.render()`` keeps its
own quality (``render_quality``), for videos.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from manip_env.errors import InvalidOptionError, check_choice

OBS_MODES = ("state", "rgb", "depth", "rgbd")
CAMERAS = ("front", "side", "top", "wrist")


@dataclass(frozen=True)
class RenderQuality:
    """What a render costs: the shadow map's size [px] (0: none), multisamples, reflections."""

    shadowsize: int
    offsamples: int
    reflections: bool


QUALITIES = {
    "fast": RenderQuality(shadowsize=0, offsamples=0, reflections=False),  # observations
    "high": RenderQuality(shadowsize=4096, offsamples=4, reflections=True),  # MuJoCo's defaults: videos
}


def image_keys(obs_mode: str, cameras: tuple[str, ...]) -> list[str]:
    """The Dict observation's image entries: ``{camera}_rgb`` and/or ``{camera}_depth`` per camera."""
    kinds = {"state": (), "rgb": ("rgb",), "depth": ("depth",), "rgbd": ("rgb", "depth")}[obs_mode]
    return [f"{cam}_{kind}" for cam in cameras for kind in kinds]


def check_cameras(cameras) -> tuple[str, ...]:
    """Camera names as a tuple: at least one, each known, none twice."""
    if isinstance(cameras, str):
        cameras = (cameras,)
    try:
        cameras = tuple(cameras)
    except TypeError:
        raise InvalidOptionError("cameras", cameras, f"a sequence of camera names from {CAMERAS}") from None
    if not cameras or len(set(cameras)) != len(cameras):
        raise InvalidOptionError("cameras", cameras, f"one or more distinct names from {CAMERAS}")
    for cam in cameras:
        check_choice("camera", cam, CAMERAS)
    return cameras


def check_image_size(image_size) -> tuple[int, int]:
    """(height, width) [px] from an int (square) or a pair, each 8 to 1024."""
    size = (image_size, image_size) if isinstance(image_size, (int, np.integer)) else image_size
    try:
        h, w = (int(s) for s in size)
        ok = all(isinstance(s, (int, np.integer)) and not isinstance(s, bool) for s in size)
    except (TypeError, ValueError):
        ok = False
    if not ok or not (8 <= h <= 1024 and 8 <= w <= 1024):
        raise InvalidOptionError("image_size", image_size, "an int or (height, width), 8 to 1024 px")
    return h, w


class CameraRig:
    """Offscreen rgb and/or depth images of ``cameras`` (names in the model) at ``height`` x
    ``width``: ``render(data)`` fills and returns ``rgb[i]`` (uint8 [H, W, 3]) and ``depth[i]``
    (float32 [H, W, 1], distance along the camera's axis [m]) for each camera i, the arrays
    reused from call to call (copy what you keep). With ``segmentation`` the rgb pass renders
    geom ids instead of colours: ``segment_geoms(i)`` gives each pixel's geom id (-1: none)."""

    def __init__(self, model: mujoco.MjModel, cameras: tuple[str, ...], height: int, width: int, *,
                 rgb: bool = True, depth: bool = False, quality: str = "fast", segmentation: bool = False) -> None:
        check_choice("render quality", quality, tuple(QUALITIES))
        q = QUALITIES[quality]
        self.model, self.height, self.width = model, height, width
        glob = model.vis.global_
        if width > glob.offwidth or height > glob.offheight:
            raise InvalidOptionError("image size", (height, width), f"at most the model's offscreen buffer "
                                     f"{glob.offheight} x {glob.offwidth} px")
        self._gl = mujoco.GLContext(width, height)
        self._gl.make_current()
        vq = model.vis.quality
        saved = (vq.shadowsize, vq.offsamples)
        vq.shadowsize, vq.offsamples = q.shadowsize, q.offsamples  # read when the context is made
        try:
            self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        finally:
            vq.shadowsize, vq.offsamples = saved
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._con.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR  # reversed z: precise far away too
        self._scene = mujoco.MjvScene(model, maxgeom=2000)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = q.shadowsize > 0
        self._scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = q.reflections
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = segmentation
        self._scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = segmentation
        self.segmentation = segmentation
        self._segment_maps: list[np.ndarray] = [np.zeros(1, np.int32) for _ in cameras]
        self._opt, self._pert = mujoco.MjvOption(), mujoco.MjvPerturb()
        self._cams = []
        for name in cameras:
            cam = mujoco.MjvCamera()
            cam.type, cam.fixedcamid = mujoco.mjtCamera.mjCAMERA_FIXED, model.camera(name).id
            self._cams.append(cam)
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._want_rgb, self._want_depth = rgb, depth
        self._rgb_buf = np.zeros((height, width, 3), np.uint8)
        self._depth_buf = np.zeros((height, width), np.float32)
        self.rgb = [np.zeros((height, width, 3), np.uint8) for _ in cameras]
        self.depth = [np.zeros((height, width, 1), np.float32) for _ in cameras]
        extent = model.stat.extent
        self.near, self.far = model.vis.map.znear * extent, model.vis.map.zfar * extent

    def render(self, data: mujoco.MjData) -> tuple[list[np.ndarray], list[np.ndarray]]:
        self._gl.make_current()
        m, rgb_buf, depth_buf = self.model, self._rgb_buf, self._depth_buf
        for i, cam in enumerate(self._cams):
            mujoco.mjv_updateScene(m, data, self._opt, self._pert, cam, mujoco.mjtCatBit.mjCAT_ALL, self._scene)
            mujoco.mjr_render(self._rect, self._scene, self._con)
            mujoco.mjr_readPixels(rgb_buf if self._want_rgb else None, depth_buf if self._want_depth else None,
                                  self._rect, self._con)
            if self._want_rgb:  # OpenGL's rows run bottom-up
                self.rgb[i][:] = rgb_buf[::-1]
            if self.segmentation:  # pixel colour = the scene geom's segid + 1; kept: geom ids (else -1)
                geoms = self._scene.geoms[:self._scene.ngeom]
                lut = np.full(self._scene.ngeom + 1, -1, np.int32)
                for g in geoms:
                    if g.objtype == mujoco.mjtObj.mjOBJ_GEOM:
                        lut[g.segid + 1] = g.objid
                self._segment_maps[i] = lut
            if self._want_depth:  # MuJoCo's reversed-z buffer (1 near, 0 far) to metres along the camera's axis
                d = self.depth[i][..., 0]
                np.multiply(depth_buf[::-1], self.far - self.near, out=d)
                np.add(d, self.near, out=d)
                np.divide(self.near * self.far, d, out=d)
        return self.rgb, self.depth

    def segment_geoms(self, camera_index: int) -> np.ndarray:
        """Each pixel's geom id [H, W] (-1: background or not a geom) of the last render."""
        rgb = self.rgb[camera_index].astype(np.int64)
        ids = rgb[..., 0] + (rgb[..., 1] << 8) + (rgb[..., 2] << 16)
        lut = self._segment_maps[camera_index]
        return np.where(ids < len(lut), lut[np.minimum(ids, len(lut) - 1)], -1)

    def intrinsics(self, camera_index: int) -> np.ndarray:
        """The 3x3 pinhole matrix [px] of camera ``camera_index`` (MuJoCo's fovy is vertical)."""
        fovy = np.deg2rad(self.model.cam_fovy[self._cams[camera_index].fixedcamid])
        f = 0.5 * self.height / np.tan(fovy / 2)
        return np.array([[f, 0.0, self.width / 2], [0.0, f, self.height / 2], [0.0, 0.0, 1.0]])

    def close(self) -> None:
        """Free the GL objects in this rig's own context (also on garbage collection, where
        MjrContext's own finalizer would free them in whichever context is current)."""
        if getattr(self, "_gl", None) is not None:
            self._gl.make_current()
            self._con.free()
            self._gl.free()
            self._gl = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown: GL may be gone already
            pass
