"""Off-screen rendering of one MuJoCo camera: RGB and ground-truth segmentation.

A thin layer over MuJoCo's low-level renderer (mjv_updateScene / mjr_render /
mjr_readPixels) instead of mujoco.Renderer, so one scene update serves both the RGB
and the segmentation pass, buffers are reused, and segment ids map to object ids
through a cached lookup table instead of a Python loop per frame. `render_alone` re-draws
the last scene's segmentation with one object alone (the others moved out of sight),
for the pixels it would cover if nothing hid it.
"""

from __future__ import annotations

import mujoco
import numpy as np
import numpy.typing as npt
from mujoco import gl_context

from fan_core.types import ImageU8

Int32Image = npt.NDArray[np.int32]


class RenderError(RuntimeError):
    """The off-screen OpenGL context could not be made or the camera cannot render."""


class CameraRenderer:
    def __init__(self, model: mujoco.MjModel, camera: str, width: int, height: int,
                 hidden_groups: tuple[int, ...] = (3,), geom_labels: np.ndarray | None = None
                 ) -> None:
        """`geom_labels`: (ngeom,) int32 label per model geom for segmentation (0 = none)."""
        buf_w, buf_h = model.vis.global_.offwidth, model.vis.global_.offheight
        if width > buf_w or height > buf_h:
            raise RenderError(f"camera {width}x{height} exceeds the model's off-screen buffer "
                              f"{buf_w}x{buf_h}; raise <visual><global offwidth/offheight>")
        cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if cam_id < 0:
            raise RenderError(f"model has no camera named {camera!r}")
        self.width, self.height = width, height
        self._model = model
        if gl_context.GLContext is None:
            raise RenderError("no OpenGL backend: set MUJOCO_GL=egl (or osmesa) before "
                              "importing mujoco")
        try:
            self._gl = gl_context.GLContext(width, height)
            self._gl.make_current()
            self._ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        except Exception as err:  # noqa: BLE001 - backend errors have many types
            raise RenderError(f"cannot create an off-screen OpenGL context ({err}); with "
                              f"MUJOCO_GL=egl install libegl1 + Mesa, or try "
                              f"MUJOCO_GL=osmesa") from err
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._ctx)
        self._scene = mujoco.MjvScene(model, maxgeom=max(100, 2 * model.ngeom + 50))
        self._option = mujoco.MjvOption()
        for g in hidden_groups:
            self._option.geomgroup[g] = 0
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._camera.fixedcamid = cam_id
        self._perturb = mujoco.MjvPerturb()
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._rgb = np.empty((height, width, 3), dtype=np.uint8)
        self._segbuf = np.empty((height, width, 3), dtype=np.uint8)
        self._geom_labels = (np.zeros(model.ngeom, dtype=np.int32) if geom_labels is None
                             else np.asarray(geom_labels, dtype=np.int32))
        self._lut: Int32Image | None = None
        self._lut_ngeom = -1
        self._scene_labels: Int32Image = np.zeros(0, dtype=np.int32)  # per scene geom

    def _update(self, data: mujoco.MjData) -> None:
        self._gl.make_current()
        mujoco.mjv_updateScene(self._model, data, self._option, self._perturb, self._camera,
                               mujoco.mjtCatBit.mjCAT_ALL, self._scene)

    def render(self, data: mujoco.MjData, segmentation: bool = False
               ) -> tuple[ImageU8, Int32Image | None]:
        """RGB (H, W, 3) uint8, and the (H, W) int32 label image when asked."""
        self._update(data)
        mujoco.mjr_render(self._rect, self._scene, self._ctx)
        mujoco.mjr_readPixels(self._rgb, None, self._rect, self._ctx)
        rgb = self._rgb[::-1].copy()  # OpenGL rows run bottom-up; the copy is the caller's
        if not segmentation:
            return rgb, None
        return rgb, self._render_segmentation()

    def _render_segmentation(self) -> Int32Image:
        """The (H, W) label image of the current scene (new array)."""
        flags = self._scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 1
        flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 1
        try:
            mujoco.mjr_render(self._rect, self._scene, self._ctx)
            mujoco.mjr_readPixels(self._segbuf, None, self._rect, self._ctx)
        finally:
            flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 0
            flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 0
        lut = self._segment_lut()
        view = self._segbuf[::-1]
        if len(lut) <= 256:  # one channel encodes every segment id
            return np.take(lut, view[:, :, 0])
        ids = (view[:, :, 0].astype(np.int32) | (view[:, :, 1].astype(np.int32) << 8)
               | (view[:, :, 2].astype(np.int32) << 16))
        return lut[np.minimum(ids, len(lut) - 1)]

    def render_alone(self, data: mujoco.MjData, label: int) -> Int32Image:
        """The segmentation of the scene last rendered from `data` with every labelled
        object but `label` moved out of sight (so nothing hides it). One extra
        segmentation pass; the scene is left as it was."""
        self._segment_lut()
        others = np.flatnonzero((self._scene_labels != 0) & (self._scene_labels != label))
        geoms = self._scene.geoms
        # Far below the ground and beyond the far clipping plane: not drawn at all.
        away = data.cam_xpos[self._camera.fixedcamid] - np.array([0.0, 0.0, 1e7])
        saved = [geoms[int(i)].pos.copy() for i in others]
        try:
            for i in others:
                geoms[int(i)].pos[:] = away
            self._gl.make_current()
            return self._render_segmentation()
        finally:
            for i, pos in zip(others, saved, strict=True):
                geoms[int(i)].pos[:] = pos

    def _segment_lut(self) -> Int32Image:
        """Segment colour (scene geom index + 1) -> label. The scene holds the same
        geoms in the same order every frame (fixed model, fixed options), so the table
        is rebuilt only when the scene's geom count changes."""
        scn = self._scene
        if self._lut is not None and scn.ngeom == self._lut_ngeom:
            return self._lut
        lut = np.zeros(scn.ngeom + 1, dtype=np.int32)
        scene_labels = np.zeros(scn.ngeom, dtype=np.int32)
        for i in range(scn.ngeom):
            g = scn.geoms[i]
            if g.objtype == mujoco.mjtObj.mjOBJ_GEOM:
                scene_labels[i] = self._geom_labels[g.objid]
                if g.segid >= 0:
                    lut[g.segid + 1] = scene_labels[i]
        self._lut, self._lut_ngeom, self._scene_labels = lut, scn.ngeom, scene_labels
        return lut

    def close(self) -> None:
        if getattr(self, "_ctx", None) is not None:
            self._gl.make_current()
            self._ctx.free()
            self._ctx = None
        if getattr(self, "_gl", None) is not None:
            self._gl.free()
            self._gl = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown may have torn GL down
            pass
