"""OpenGL drawing: an offscreen EGL context, the mesh on the GPU, one program per shading mode.

The renderer draws into a float32 RGBA framebuffer (linear radiance, alpha = coverage) and
reads it back as ``(rows, cols, 4)`` with row 0 at the top. It never encodes: see ``viewer.color``.
moderngl is imported here and only when a context is made.
"""
from __future__ import annotations

import numpy as np

from core.errors import UserError
from viewer.camera import Camera
from viewer.shading import MODES, VERTEX_SHADER, fragment_shader

EGL_PACKAGES = "libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri"


def create_offscreen_context(*, libegl: str | None = None):
    """A headless OpenGL 3.3+ context through EGL (a GPU, or Mesa's llvmpipe without one).

    Raises
    ------
    UserError
        EGL or OpenGL is missing or too old; the hint names the Debian packages.
    """
    try:
        import moderngl
    except ImportError as exc:
        raise UserError("viewer", f"moderngl is not installed ({exc})", hint="pip install moderngl") from None
    kwargs = {"libegl": libegl} if libegl else {}
    try:
        ctx = moderngl.create_standalone_context(backend="egl", require=330, **kwargs)
    except Exception as exc:  # noqa: BLE001 - glcontext raises bare Exception for a missing library
        reason = str(exc).strip() or type(exc).__name__
        raise UserError("OpenGL (EGL)", f"cannot create an offscreen context ({reason})",
                        hint=f"install the Debian packages: apt-get install {EGL_PACKAGES}") from None
    return ctx


class Renderer:
    """Draws one :class:`viewer.scene.Scene` in any mode.

    Parameters
    ----------
    ctx : moderngl.Context
    scene : Scene
    luts : dict
        ``mode -> Lut`` for the LUT modes to be drawn (see ``viewer.scene.mode_luts``).
    kappa_display_max_per_mm : float
        Curvature shown white in the curvature view.
    scene_scale_mm_per_unit : float
    measured_range_per_mm : (float, float)
        The least and most curved measured sphere, for the ``range`` view.
    """

    def __init__(self, ctx, scene, luts: dict, *, kappa_display_max_per_mm: float = 0.07,
                 scene_scale_mm_per_unit: float = 1.0, measured_range_per_mm=(0.0, 3.0e38)):
        self.ctx = ctx
        self.scene = scene
        self.luts = dict(luts)
        self.kappa_display_max_per_unit = float(kappa_display_max_per_mm) * float(scene_scale_mm_per_unit)
        self.measured_range_per_unit = tuple(min(float(k) * float(scene_scale_mm_per_unit), 3.0e38)
                                             for k in measured_range_per_mm)
        data = np.concatenate([scene.vertices, scene.normals, scene.kappa_per_unit[:, None]], axis=1)
        self._vbo = ctx.buffer(np.ascontiguousarray(data, dtype=np.float32).tobytes())
        self._ibo = ctx.buffer(np.ascontiguousarray(scene.faces, dtype=np.uint32).tobytes())
        self._programs: dict = {}
        self._vaos: dict = {}
        self._textures: dict = {}
        self._fbo = None
        self._fbo_size = None

    # -- resources
    def _program(self, mode: str):
        if mode not in self._programs:
            if MODES[mode].uses_lut and mode not in self.luts:
                raise ValueError(f"mode {mode!r}: no LUT given to the renderer")
            meta = self.luts[mode].metadata() if MODES[mode].uses_lut else None
            prog = self.ctx.program(vertex_shader=VERTEX_SHADER, fragment_shader=fragment_shader(mode, meta))
            self._programs[mode] = prog
            self._vaos[mode] = self.ctx.vertex_array(
                prog, [(self._vbo, "3f 3f 1f", "in_position", "in_normal", "in_kappa")],
                index_buffer=self._ibo, index_element_size=4, skip_errors=True)
            if MODES[mode].uses_lut:
                lut = self.luts[mode]
                # RGBA32F, alpha 1: the same texels, and llvmpipe filters 4 floats faster than 3
                # (its fetch costs 40 % less on a fragment-bound frame); the snippet reads .rgb
                rgba = np.concatenate([lut.values, np.ones(lut.values.shape[:2] + (1,))], axis=2)
                tex = self.ctx.texture((lut.width, lut.height), 4,
                                       np.ascontiguousarray(rgba, dtype=np.float32).tobytes(), dtype="f4")
                tex.filter = (self.ctx.LINEAR, self.ctx.LINEAR)  # no mipmaps
                tex.repeat_x = tex.repeat_y = False              # clamp to edge (the snippet clamps too)
                self._textures[mode] = tex
        return self._programs[mode]

    def framebuffer(self, width: int, height: int):
        """The float32 RGBA + depth framebuffer of this size (kept between frames)."""
        if self._fbo_size != (width, height):
            if self._fbo is not None:
                self._fbo.release()
            colour = self.ctx.texture((width, height), 4, dtype="f4")
            depth = self.ctx.depth_renderbuffer((width, height))
            self._fbo = self.ctx.framebuffer(color_attachments=[colour], depth_attachment=depth)
            self._fbo_size = (width, height)
        return self._fbo

    def set_uniforms(self, mode: str, camera: Camera, light_world, gain) -> None:
        prog = self._program(mode)
        values = {"view_proj": camera.view_proj.T.astype("f4").tobytes(),
                  "light_dir": tuple(float(x) for x in light_world),
                  "eye": tuple(float(x) for x in camera.eye),
                  "gain": tuple(float(x) for x in np.broadcast_to(np.asarray(gain, dtype=np.float64), 3)),
                  "kappa_display_max_per_unit": self.kappa_display_max_per_unit,
                  "measured_range_per_unit": self.measured_range_per_unit, "cdrf_lut": 0}
        for name, value in values.items():
            if name not in prog:
                continue  # optimised out by the compiler
            if isinstance(value, bytes):
                prog[name].write(value)
            else:
                prog[name].value = value
        if mode in self._textures:
            self._textures[mode].use(0)

    def draw(self, mode: str, camera: Camera, light_world, *, gain=1.0) -> None:
        """Draw into whatever framebuffer is bound (depth test on)."""
        self.set_uniforms(mode, camera, light_world, gain)
        self.ctx.enable(self.ctx.DEPTH_TEST)
        self._vaos[mode].render()

    def render(self, mode: str, camera: Camera, light_world, *, gain=1.0, background=(0.0, 0.0, 0.0)) -> np.ndarray:
        """Linear RGBA ``(rows, cols, 4)`` float32, row 0 at the top; background pixels have alpha 0."""
        fbo = self.framebuffer(camera.width, camera.height)
        fbo.use()
        self.ctx.viewport = (0, 0, camera.width, camera.height)
        fbo.clear(*background, 0.0, depth=1.0)
        self.draw(mode, camera, light_world, gain=gain)
        raw = fbo.read(components=4, dtype="f4")
        return np.frombuffer(raw, dtype=np.float32).reshape(camera.height, camera.width, 4)[::-1].copy()

    def release(self) -> None:
        for obj in [*self._vaos.values(), *self._programs.values(), *self._textures.values(),
                    self._vbo, self._ibo, self._fbo]:
            if obj is not None:
                obj.release()
        self._vaos.clear()
        self._programs.clear()
        self._textures.clear()
        self._fbo = None


def downsample(image: np.ndarray, factor: int) -> np.ndarray:
    """Box-filter ``(rows, cols, C)`` by an integer ``factor`` (linear values: supersampling)."""
    if factor == 1:
        return image
    r, c = image.shape[0] // factor, image.shape[1] // factor
    return image[:r * factor, :c * factor].reshape(r, factor, c, factor, -1).mean(axis=(1, 3))
