"""The eyes' renderer: MuJoCo's own image of an eye camera, pixel for pixel, for less than
half its CPU.

On llvmpipe (``MUJOCO_GL=egl`` without a GPU) the CPU goes into transforming and lighting
every vertex of every geom, and into shading every pixel of the skybox. Three things make
the image cost only what it shows; none changes a pixel of what ``mujoco.Renderer`` draws
(``tests/test_robot_sim_rendering.py`` compares both on random poses):

- **Only the geoms in the eye's view frustum are drawn.** A geom whose bounding sphere lies
  wholly behind the camera or beyond a side plane of its frustum gives no fragment, so
  leaving it out of the scene changes nothing (as long as no light casts shadows and no
  material reflects: else every geom is drawn); at the start pose 30 of the 39 geoms are
  behind or beside the eyes (the skull, the neck, the torso, the left arm).
- **The sky is the clear colour, not a drawn skybox**, when the skybox is one flat colour:
  the scene is drawn without it onto MuJoCo's black clear colour, and every byte still 0 is
  a byte of sky, given that no geom can light a channel to 0 (every drawn geom is opaque,
  untextured and has every colour channel lit to at least 1/255 by the headlight's ambient
  term alone) and that no plane is seen from behind (MuJoCo draws it transparent). Where
  these do not hold, the skybox is drawn as MuJoCo draws it.
- **The pixels are read once and flipped once**, straight into the caller's buffer
  (``mujoco.Renderer`` flips in place through a temporary copy), the sky filled in the same
  pass.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from robot_sim import mjcf

#: A geom is left out only if its bounding sphere is this far (m) beyond a frustum plane: a
#: margin for the renderer's float32 transforms.
CULL_MARGIN = 1e-3


class EyeRenderer:
    """Renders the model's eye cameras (:data:`mjcf.CAMERAS`) at ``width`` × ``height`` into
    one reused buffer. Whether the sky can be the clear colour is decided from the model's
    colours at construction. Holds a GL context: create, use and :meth:`close` it in one
    thread."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int) -> None:
        self.model = model
        self.width, self.height = width, height
        self._gl = mujoco.GLContext(width, height)
        self._gl.make_current()
        self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._context)
        self._scene = mujoco.MjvScene(model, maxgeom=max(model.ngeom, 1) + 100)
        self._option = mujoco.MjvOption()
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._cameras = {}
        for eye, name in mjcf.CAMERAS.items():
            camera = mujoco.MjvCamera()
            camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
            camera.fixedcamid = model.camera(name).id
            self._cameras[eye] = camera
        self._frustum = _frustum_planes(model, width / height)
        #: Whether geoms outside the frustum may be left out: not if one could still show as
        #: a shadow or a reflection inside it (neither is on in this model).
        self.culls = _nothing_seen_indirectly(model)
        self._cullable = (
            (model.geom_type != mujoco.mjtGeom.mjGEOM_PLANE) & (model.geom_rbound > 0) & self.culls
        )
        self._planes = np.flatnonzero(model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE)
        #: The sky's colour, one row of it (rgb bytes), if the clear colour can stand in for it.
        sky = flat_sky(model)
        self.fills_sky = sky is not None and _no_dark_pixels(model)
        self._sky_row = np.tile(np.array(sky if self.fills_sky else (0, 0, 0), np.uint8), width)
        self._read = np.empty((height, width, 3), np.uint8)  # bottom row first, as GL reads
        self._mask = np.empty((height, width * 3), np.uint8)
        self._pixels = np.empty((height, width, 3), np.uint8)
        self._groups = model.geom_group.copy()  # the model's, kept while culled geoms are hidden
        #: Geoms drawn in the last render (for tests and benchmarks).
        self.drawn = 0

    def render(self, data: mujoco.MjData, eye: str) -> np.ndarray:
        """The eye's image of ``data`` now: (height, width, 3) uint8 RGB, row 0 at the top, in a
        buffer the next render overwrites."""
        model = self.model
        camera = self._cameras[eye]
        np.copyto(self._groups, model.geom_group)
        model.geom_group[self._outside(data, camera.fixedcamid)] = mjcf.HIDDEN_GROUP
        try:
            mujoco.mjv_updateScene(
                model,
                data,
                self._option,
                None,
                camera,
                mujoco.mjtCatBit.mjCAT_ALL.value,
                self._scene,
            )
        finally:
            np.copyto(model.geom_group, self._groups)
        self.drawn = self._scene.ngeom
        fill = self.fills_sky and not self._behind_a_plane(data, camera.fixedcamid)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = not fill
        self._gl.make_current()
        mujoco.mjr_render(self._rect, self._scene, self._context)
        mujoco.mjr_readPixels(self._read, None, self._rect, self._context)
        rows = self._read.reshape(self.height, self.width * 3)[::-1]
        out = self._pixels.reshape(self.height, self.width * 3)
        if fill:  # out = rows + sky where rows == 0 (a sky byte), in three vector passes
            np.equal(rows, 0, out=self._mask.view(bool))
            np.multiply(self._mask, self._sky_row, out=self._mask)
            np.add(rows, self._mask, out=out)
        else:
            np.copyto(out, rows)
        return self._pixels

    def _outside(self, data: mujoco.MjData, camera: int) -> np.ndarray:
        """Per geom, whether its bounding sphere lies wholly outside the camera's frustum."""
        # Geom centres in the camera frame (MuJoCo's camera looks along its −z).
        local = (data.geom_xpos - data.cam_xpos[camera]) @ data.cam_xmat[camera].reshape(3, 3)
        distance = local @ self._frustum[camera].T  # (ngeom, 5): signed, > 0 outside
        return self._cullable & (distance.max(axis=1) > self.model.geom_rbound + CULL_MARGIN)

    def _behind_a_plane(self, data: mujoco.MjData, camera: int) -> bool:
        """Whether the camera sees a plane from behind (MuJoCo then draws it transparent)."""
        for plane in self._planes:
            normal = data.geom_xmat[plane].reshape(3, 3)[:, 2]
            if (data.cam_xpos[camera] - data.geom_xpos[plane]) @ normal < 0.0:
                return True
        return False

    def close(self) -> None:
        if self._gl is None:
            return
        self._gl.make_current()
        self._context.free()
        self._gl.free()
        self._gl = None


def flat_sky(model: mujoco.MjModel) -> tuple[int, int, int] | None:
    """The rgb bytes of the model's skybox if it is one flat colour (what MuJoCo draws with it:
    the texture unlit, modulated by white), else None; (0, 0, 0), MuJoCo's clear colour, if
    there is no skybox."""
    skyboxes = np.flatnonzero(model.tex_type == mujoco.mjtTexture.mjTEXTURE_SKYBOX)
    if len(skyboxes) == 0:
        return (0, 0, 0)
    sky = skyboxes[0]  # MuJoCo draws the first
    if model.tex_nchannel[sky] != 3:
        return None
    size = model.tex_width[sky] * model.tex_height[sky] * 3
    texels = model.tex_data[model.tex_adr[sky] : model.tex_adr[sky] + size].reshape(-1, 3)
    if not (texels == texels[0]).all():
        return None
    return tuple(int(c) for c in texels[0])


def _nothing_seen_indirectly(model: mujoco.MjModel) -> bool:
    """Whether no geom can show in an image other than where it is: no light casts shadows
    and no material reflects."""
    shadows = bool(model.light_castshadow.any()) and model.vis.quality.shadowsize > 0
    return not shadows and not (model.mat_reflectance > 0).any()


def _no_dark_pixels(model: mujoco.MjModel) -> bool:
    """Whether no geom the eyes can draw lights any channel of a pixel to 0: all opaque,
    untextured, and the headlight's ambient term alone gives every channel ≥ 1/255 (the
    renderer's scene draws no fog); and no infinite plane (MuJoCo's haze is drawn with the
    skybox over one)."""
    rgba = model.geom_rgba  # every geom, whatever its group: a fault may show a hidden one
    ambient = float(np.min(model.vis.headlight.ambient)) if model.vis.headlight.active else 0.0
    plane = model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE
    infinite = plane & (model.geom_size[:, :2] == 0).any(axis=1)
    return bool(
        (model.geom_matid < 0).all()
        and (rgba[:, 3] == 1.0).all()
        and ambient * rgba[:, :3].min(initial=1.0) >= 1.0 / 255.0
        and not infinite.any()
    )


def _frustum_planes(model: mujoco.MjModel, aspect: float) -> np.ndarray:
    """Per camera, the outward unit normals of its four side planes and of its own plane
    (z = 0, just behind the near plane) in the camera frame, all through its origin: a
    (ncam, 5, 3) array whose products with a point are its signed distances beyond them.
    Zeros (nothing culled) for a camera whose frustum is not its fovy's: orthographic, or
    set by a sensor size."""
    planes = np.zeros((model.ncam, 5, 3))
    for cam in range(model.ncam):
        if model.cam_projection[cam] != mujoco.mjtProjection.mjPROJ_PERSPECTIVE or (
            model.cam_sensorsize[cam].any()
        ):
            continue
        ty = math.tan(math.radians(model.cam_fovy[cam]) / 2.0)
        tx = ty * aspect
        planes[cam, :4] = [
            np.array([1.0, 0.0, tx]) / math.hypot(1.0, tx),  # x > tx·depth (depth = −z)
            np.array([-1.0, 0.0, tx]) / math.hypot(1.0, tx),
            np.array([0.0, 1.0, ty]) / math.hypot(1.0, ty),
            np.array([0.0, -1.0, ty]) / math.hypot(1.0, ty),
        ]
        planes[cam, 4] = (0.0, 0.0, 1.0)  # z > 0: behind the camera
    return planes


__all__ = ["CULL_MARGIN", "EyeRenderer", "flat_sky"]
