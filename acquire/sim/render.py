"""Render the simulated rig: the sensor, a noisy Bayer exposure and the rig's imperfections.

The radiance images themselves (a lit sphere through the camera) are :mod:`core.render`'s.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.errors import UserError, did_you_mean
from core.optics import PinholeCamera, angle_between


@dataclass(frozen=True)
class Sensor:
    """A 14-bit RGGB Bayer sensor.

    Attributes
    ----------
    black_level_dn, white_level_dn : int
    gain_e_per_dn : float
        Electrons per digital number (shot noise: Poisson in electrons).
    read_noise_dn : float
    sensitivity_rgb : tuple of 3 floats
        Relative channel response; the DNG's AsShotNeutral is this vector over its green value.
    dn_per_radiance_s : float
        Digital numbers per unit relative radiance per second of exposure (green channel).
    """
    black_level_dn: int = 512
    white_level_dn: int = 16383
    gain_e_per_dn: float = 1.5
    read_noise_dn: float = 2.0
    sensitivity_rgb: tuple[float, float, float] = (0.55, 1.0, 0.75)
    dn_per_radiance_s: float = 240000.0
    cfa: str = "RGGB"                    # the 2x2 tile read row by row: RGGB, BGGR, GRBG or GBRG
    black_levels_dn: tuple | None = None  # per photosite of the tile (row by row), else black_level_dn
    masked_px: tuple = (0, 0)            # (top, left) optically black rows and columns before the image
    linearization: str | list | None = None  # None, a curve of LINEARIZATION_CURVES, or a table (codes -> DN)

    @property
    def pattern(self) -> np.ndarray:
        """Channel (0 R, 1 G, 2 B) of the 2x2 CFA tile."""
        if self.cfa not in ("RGGB", "BGGR", "GRBG", "GBRG"):
            raise ValueError(f"cfa: expected RGGB, BGGR, GRBG or GBRG, got {self.cfa!r}")
        return np.array(["RGB".index(c) for c in self.cfa], dtype=np.int8).reshape(2, 2)

    @property
    def black_tile_dn(self) -> np.ndarray:
        """The black level (2, 2) of each photosite of the tile."""
        if self.black_levels_dn is None:
            return np.full((2, 2), float(self.black_level_dn))
        return np.asarray(self.black_levels_dn, dtype=np.float64).reshape(2, 2)

    def linearization_table(self) -> np.ndarray | None:
        """The DNG LinearizationTable (uint16, increasing: the linear DN of each stored code), or None."""
        if self.linearization is None:
            return None
        if isinstance(self.linearization, str):
            return LINEARIZATION_CURVES[self.linearization]()
        return np.asarray(self.linearization, dtype=np.uint16)

    @property
    def as_shot_neutral(self) -> tuple[float, float, float]:
        g = self.sensitivity_rgb[1]
        return tuple(s / g for s in self.sensitivity_rgb)


def log_stops_12bit() -> np.ndarray:
    """The Blackmagic Pocket 4K's 12-bit table (read from ../shared/realdata's file, and equal to it
    code for code): linear to code 1024, then one stop per 512 codes, linear within each stop, to
    65472 at code 4095 (a step of 64 DN in the top stop)."""
    codes = np.arange(4096, dtype=np.float64)
    stop = np.clip((codes - 1024.0) // 512.0, 0, None)
    base = 1024.0 * 2.0 ** stop
    out = np.where(codes < 1024, codes, base + (codes - 1024.0 - 512.0 * stop) * base / 512.0)
    return out.astype(np.uint16)


def square_law_12bit() -> np.ndarray:
    """12-bit codes to 14-bit values by a square law (a companding curve), strictly increasing:
    code c stores max(c, rint(16383 (c / 4095)^2)) (its first codes are linear, one DN apart)."""
    c = np.arange(4096, dtype=np.float64)
    return np.maximum(c, np.rint(16383.0 * (c / 4095.0) ** 2)).astype(np.uint16)


#: named linearization curves of ``Sensor.linearization`` (each returns its table)
LINEARIZATION_CURVES = {"log-stops-12bit": log_stops_12bit, "square-law-12bit": square_law_12bit}

_CFAS = ("RGGB", "BGGR", "GRBG", "GBRG")


def check_sensor(d: dict, where: str) -> "Sensor":
    """A :class:`Sensor` from ``d`` (simulation.json's ``sensor``), or a one-line UserError naming the
    key and what was expected."""
    known = tuple(Sensor.__dataclass_fields__)
    for k in d:
        if k not in known:
            raise UserError(where, f"sensor.{k}: not a sensor setting",
                            hint=did_you_mean(k, known) or f"one of {', '.join(known)}")

    def fail(key, expected, got):
        raise UserError(where, f"sensor.{key}: expected {expected}, got {got!r}")

    def integer(key, lo, hi):
        v = d.get(key, getattr(Sensor, key))
        if isinstance(v, bool) or not isinstance(v, (int, float)) or v != int(v) or not lo <= v <= hi:
            fail(key, f"a whole number {lo}..{hi}", v)
        return int(v)

    def positive(key):
        v = d.get(key, getattr(Sensor, key))
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0:
            fail(key, "a number > 0", v)

    white = integer("white_level_dn", 2, 65535)
    integer("black_level_dn", 0, white - 1)
    for key in ("gain_e_per_dn", "dn_per_radiance_s"):
        positive(key)
    rn = d.get("read_noise_dn", Sensor.read_noise_dn)
    if isinstance(rn, bool) or not isinstance(rn, (int, float)) or not np.isfinite(rn) or rn < 0:
        fail("read_noise_dn", "a number >= 0", rn)
    sens = d.get("sensitivity_rgb", Sensor.sensitivity_rgb)
    if not isinstance(sens, (list, tuple)) or len(sens) != 3 or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) and v > 0 for v in sens):
        fail("sensitivity_rgb", "3 numbers > 0 (R, G, B)", sens)
    cfa = d.get("cfa", Sensor.cfa)
    if cfa not in _CFAS:
        fail("cfa", f"one of {', '.join(_CFAS)} (the 2x2 tile row by row)", cfa)
    bl = d.get("black_levels_dn")
    if bl is not None and (not isinstance(bl, (list, tuple)) or len(bl) != 4 or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and v == int(v) and 0 <= v < white for v in bl)):
        fail("black_levels_dn", f"null or 4 whole numbers 0..{white - 1} (the 2x2 tile row by row)", bl)
    m = d.get("masked_px", (0, 0))
    if not isinstance(m, (list, tuple)) or len(m) != 2 or not all(
            isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 4096 and v % 2 == 0 for v in m):
        fail("masked_px", "[top, left]: even whole numbers 0..4096 (whole CFA tiles)", m)
    lin = d.get("linearization")
    if isinstance(lin, str):
        if lin not in LINEARIZATION_CURVES:
            fail("linearization", f"null, a table or one of {', '.join(LINEARIZATION_CURVES)}", lin)
    elif lin is not None:
        t = np.asarray(lin) if isinstance(lin, (list, tuple)) else None
        if t is None or t.ndim != 1 or not 2 <= t.size <= 65536 or not np.issubdtype(t.dtype, np.integer) \
                or t.min() < 0 or t.max() > 65535 or np.any(np.diff(t) <= 0):
            fail("linearization", "null, a curve's name or a strictly increasing list of 2..65536 whole "
                 "numbers 0..65535", lin if not isinstance(lin, (list, tuple)) else f"a list of {len(lin)}")
    kw = dict(d)
    for key in ("sensitivity_rgb", "masked_px"):
        if key in kw:
            kw[key] = tuple(kw[key])
    if kw.get("black_levels_dn") is not None:
        kw["black_levels_dn"] = tuple(int(v) for v in kw["black_levels_dn"])
    return Sensor(**kw)


def bayer_channel_index(rows: int, cols: int) -> np.ndarray:
    """Channel (0 R, 1 G, 2 B) of each photosite of an RGGB mosaic, shape (rows, cols)."""
    idx = np.ones((rows, cols), dtype=np.int8)
    idx[0::2, 0::2] = 0
    idx[1::2, 1::2] = 2
    return idx


def expose(radiance: np.ndarray, *, exposure_s: float, sensor: Sensor, rng: np.random.Generator,
           dark_current_dn_per_s: float = 0.0) -> np.ndarray:
    """A raw mosaic (rows, cols) uint16 (the sensor's CFA) from a radiance image (rows, cols, 3): noise, black level, clipping."""
    rows, cols = radiance.shape[:2]
    if rows % 2 or cols % 2:
        raise ValueError(f"radiance: expected even image dimensions, got {rows}x{cols}")
    ch = bayer_channel_index(rows, cols) if sensor.cfa == "RGGB" else np.tile(sensor.pattern, (rows // 2, cols // 2))
    sens = np.asarray(sensor.sensitivity_rgb)[ch]
    signal_dn = np.take_along_axis(radiance, ch[..., None].astype(np.intp), axis=2)[..., 0]
    signal_dn = np.maximum(signal_dn, 0.0) * sens * exposure_s * sensor.dn_per_radiance_s
    signal_dn = signal_dn + dark_current_dn_per_s * exposure_s
    electrons = rng.poisson(signal_dn * sensor.gain_e_per_dn)
    dn = electrons / sensor.gain_e_per_dn + rng.normal(0.0, sensor.read_noise_dn, size=signal_dn.shape)
    black = sensor.black_level_dn if sensor.black_levels_dn is None else np.tile(sensor.black_tile_dn,
                                                                              (rows // 2, cols // 2))
    dn = np.rint(dn + black)
    return np.clip(dn, 0, sensor.white_level_dn).astype(np.uint16)


def disc_kernel(diameter_px: float, *, supersample: int = 8) -> np.ndarray:
    """A thin lens' defocus blur: a uniform disc (the circle of confusion) of ``diameter_px``,
    area-sampled on the pixel grid (``supersample`` sub-pixels a side), summing to 1.

    A straight edge blurred by it rises from 0 to 1 over ``diameter_px`` (its edge width).
    """
    r = 0.5 * float(diameter_px)
    n = int(np.ceil(r + 0.5))
    offs = (np.arange(supersample) + 0.5) / supersample - 0.5
    g = np.arange(-n, n + 1, dtype=np.float64)
    sy = (g[:, None] + offs[None, :]).ravel()
    inside = (sy[:, None] ** 2 + sy[None, :] ** 2) <= r * r
    k = inside.reshape(2 * n + 1, supersample, 2 * n + 1, supersample).mean(axis=(1, 3))
    return k / k.sum()


def motion_kernel(length_px: float, angle_deg: float, *, supersample: int = 8) -> np.ndarray:
    """Motion blur: a uniform line segment of ``length_px`` at ``angle_deg`` (from the image's x axis
    towards +y), area-sampled on the pixel grid (``supersample`` steps a pixel along it), summing to 1.

    A straight edge across the motion rises from 0 to 1 over ``length_px`` times the sine of the
    angle between edge and motion; an edge along it stays sharp.
    """
    n = int(np.ceil(0.5 * float(length_px) + 1.0))
    t = (np.arange(int(np.ceil(length_px * supersample)) + 1) / max(np.ceil(length_px * supersample), 1) - 0.5) \
        * float(length_px)
    a = np.radians(angle_deg)
    xs, ys = t * np.cos(a) + n, t * np.sin(a) + n
    k = np.zeros((2 * n + 1, 2 * n + 1))
    # bilinear splat of each sample point: the segment's light shared between its neighbouring pixels
    x0, y0 = np.floor(xs).astype(int), np.floor(ys).astype(int)
    fx, fy = xs - x0, ys - y0
    for dy, wy in ((0, 1.0 - fy), (1, fy)):
        for dx, wx in ((0, 1.0 - fx), (1, fx)):
            np.add.at(k, (np.clip(y0 + dy, 0, 2 * n), np.clip(x0 + dx, 0, 2 * n)), wy * wx)
    return k / k.sum()


def defocus(radiance: np.ndarray, diameter_px: float, *, background: float = 0.0,
            kernel: np.ndarray | None = None) -> np.ndarray:
    """``radiance`` (rows, cols, 3) seen through a defocused thin lens: each channel convolved with
    :func:`disc_kernel` (light is conserved; the frame's edge is padded with ``background``).
    ``kernel``: another blur (odd square, summing to 1, e.g. :func:`motion_kernel`) instead.

    Only the part that differs from ``background`` is convolved (its bounding box, padded by the
    kernel), so a sphere in a 24 MP frame costs its own size, not the frame's.
    """
    if kernel is None and diameter_px <= 1e-9:
        return radiance
    from scipy.signal import fftconvolve

    k = disc_kernel(diameter_px) if kernel is None else kernel
    n = k.shape[0] // 2
    diff = np.any(radiance != background, axis=2)
    if not diff.any():
        return radiance
    rows, cols = np.nonzero(diff.any(axis=1))[0], np.nonzero(diff.any(axis=0))[0]
    y0, y1 = max(rows[0] - n, 0), min(rows[-1] + n + 1, radiance.shape[0])
    x0, x1 = max(cols[0] - n, 0), min(cols[-1] + n + 1, radiance.shape[1])
    out = radiance.copy()
    part = radiance[y0:y1, x0:x1] - background
    part = np.pad(part, ((n, n), (n, n), (0, 0)))
    for c in range(radiance.shape[2]):
        out[y0:y1, x0:x1, c] = fftconvolve(part[..., c], k, mode="valid") + background
    return out


def coverage(camera: PinholeCamera, centre_mm, radius_mm: float) -> np.ndarray:
    """Fraction (rows, cols) of each pixel the sphere's silhouette covers: a linear ramp over one
    pixel of the angular distance to the silhouette cone (the edge's partial-area value, closely)."""
    c = np.asarray(centre_mm, dtype=np.float64)
    ys, xs = np.mgrid[0:camera.height_px, 0:camera.width_px].astype(np.float64)
    ang = angle_between(camera.rays(xs, ys), np.broadcast_to(c / np.linalg.norm(c), (*xs.shape, 3)))
    beta = np.arcsin(radius_mm / np.linalg.norm(c))
    return np.clip(0.5 + (beta - ang) * camera.focal_px, 0.0, 1.0)


def apply_conditions(radiance: np.ndarray, config, camera: PinholeCamera | None = None, centre_mm=None,
                     radius_mm: float | None = None) -> np.ndarray:
    """The conditions of ``config`` (a SimConfig) applied to a sphere's radiance image, in the order
    light meets them: a background that is not black behind the sphere (``background_level``), a
    support hiding the bottom of the sphere (``support_cover``: the fraction of the outline's
    height a cup in front of it hides, at radiance ``support_level``), the lens' defocus
    (``defocus_px``), motion blur (``motion_px`` long at ``motion_angle_deg``), dust on the sensor
    (``dust_spots``: :func:`dust_transmission`) and vignetting (``vignetting``: the fraction of light lost in the frame's
    corners, falling as the square of the distance from the centre). Returns ``radiance`` itself
    when all are off (the default: the clean world, bit for bit).
    """
    bg = getattr(config, "background_level", 0.0)
    cover = getattr(config, "support_cover", 0.0)
    if (bg or cover) and camera is not None:
        cov = coverage(camera, centre_mm, radius_mm)
        radiance = radiance + (bg * (1.0 - cov))[..., None]
        if cover:
            c = np.asarray(centre_mm, dtype=np.float64)
            (cx, cy), r = camera.project(c), camera.focal_px * np.tan(np.arcsin(radius_mm / np.linalg.norm(c)))
            top = cy + r * (1.0 - 2.0 * cover)           # the cup's rim, a straight line across the sphere
            ys, xs = np.mgrid[0:camera.height_px, 0:camera.width_px].astype(np.float64)
            cup = np.clip(ys - top + 0.5, 0.0, 1.0) * (np.abs(xs - cx) < 1.15 * r)
            radiance = radiance * (1.0 - cup[..., None]) + (getattr(config, "support_level", 0.0) * cup)[..., None]
    if getattr(config, "defocus_px", 0.0):
        radiance = defocus(radiance, config.defocus_px, background=config.ambient + bg)
    if getattr(config, "motion_px", 0.0):       # the sphere (or the camera) moved during the exposure
        radiance = defocus(radiance, 0.0, background=config.ambient + bg,
                           kernel=motion_kernel(config.motion_px, getattr(config, "motion_angle_deg", 0.0)))
    return lens_conditions(radiance, config, camera)


def lens_conditions(radiance: np.ndarray, config, camera: PinholeCamera | None) -> np.ndarray:
    """What every shot meets between the scene and the photosites, a flat-field shot too: dust on the
    sensor (``dust_spots``: :func:`dust_transmission`) and vignetting (``vignetting``: the fraction
    of light lost in the frame's corners, falling as the square of the distance from the centre).
    Returns ``radiance`` itself when both are off."""
    n_dust = int(getattr(config, "dust_spots", 0))
    if n_dust and camera is not None:
        radiance = radiance * dust_transmission(camera.height_px, camera.width_px, n_dust, seed=config.seed)[..., None]
    vig = getattr(config, "vignetting", 0.0)
    if vig and camera is not None:
        ys, xs = np.mgrid[0:camera.height_px, 0:camera.width_px].astype(np.float64)
        rr = ((xs - camera.cx) ** 2 + (ys - camera.cy) ** 2) / (camera.cx ** 2 + camera.cy ** 2)
        radiance = radiance * (1.0 - vig * rr)[..., None]
    return radiance


def dust_transmission(rows: int, cols: int, n_spots: int, *, seed: int) -> np.ndarray:
    """Dust on the sensor's cover glass (rows, cols): ``n_spots`` soft dark discs, the same in every
    shot (drawn from the session seed), each 0.3-1 % of the frame's width across and passing 60-90 %
    of the light (out-of-focus shadows of specks a few tenths of a mm above the sensor)."""
    rng = np.random.default_rng([seed, 13])
    out = np.ones((rows, cols))
    ys, xs = np.ogrid[0:rows, 0:cols]
    for _ in range(int(n_spots)):
        cy, cx = rng.uniform(0, rows), rng.uniform(0, cols)
        r = rng.uniform(0.0015, 0.005) * cols
        depth = rng.uniform(0.1, 0.4)
        # full shadow within r / 2 of its centre, fading to none at 1.5 r
        out *= 1.0 - depth * np.clip((1.5 * r - np.sqrt((ys - cy) ** 2 + (xs - cx) ** 2)) / r, 0.0, 1.0)
    return out


def sensor_defects(mosaic: np.ndarray, config, *, white_level_dn: int) -> np.ndarray:
    """Hot pixels (``hot_pixels`` photosites stuck at the white level, the same in every shot: drawn
    from the session seed) in a raw mosaic; returns ``mosaic`` itself when there are none."""
    n = int(getattr(config, "hot_pixels", 0))
    if not n:
        return mosaic
    rng = np.random.default_rng([config.seed, 11])
    out = mosaic.copy()
    out[rng.integers(0, mosaic.shape[0], n), rng.integers(0, mosaic.shape[1], n)] = white_level_dn
    return out
