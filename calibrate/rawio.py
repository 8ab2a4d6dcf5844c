"""RAW decoding to linear values (IO): black subtraction, saturation mask, white balance.

Works on LibRaw's visible mosaic directly (``raw_image_visible``), so nothing non-linear (gamma,
auto-brightness, colour conversion) can creep in: value = raw - black(channel), in DN.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from acquire.errors import UserError


@dataclass(frozen=True)
class RawFrame:
    """One decoded RAW exposure.

    Attributes
    ----------
    signal_dn : ndarray (rows, cols) float32
        Raw value minus the black level of each photosite's channel (may be slightly negative: noise).
    channel : ndarray (rows, cols) int8
        Colour of each photosite: 0 R, 1 G, 2 B.
    saturated : ndarray (rows, cols) bool
        Photosites at or above the white level.
    wb : ndarray (3,)
        White-balance multipliers (R, G, B), G = 1, from the camera's as-shot neutral.
    pattern : ndarray (2, 2) int8
        Channel of the 2x2 CFA tile at the top-left.
    white_dn : float
        White level minus black (the largest meaningful signal).
    color_matrix : ndarray (3, 3)
        XYZ -> camera matrix (LibRaw's rgb_xyz_matrix) where LibRaw knows the camera, else zeros.
    path : Path
    """
    signal_dn: np.ndarray
    channel: np.ndarray
    saturated: np.ndarray
    wb: np.ndarray
    pattern: np.ndarray
    white_dn: float
    color_matrix: np.ndarray
    path: Path

    @property
    def shape(self) -> tuple[int, int]:
        return self.signal_dn.shape


def load_raw(path: str | Path) -> RawFrame:
    """Decode a camera RAW file (anything LibRaw reads) without modifying it.

    Raises
    ------
    UserError
        Missing file, not a RAW file, truncated or corrupt data, or a non-Bayer sensor.
    """
    import rawpy

    path = Path(path)
    if not path.is_file():
        raise UserError(str(path), "shot file is missing", hint="check the 'file' of this shot in session.toml")
    if path.stat().st_size == 0:
        raise UserError(str(path), "empty file, expected a camera RAW", hint="copy the file again from the camera card")
    try:
        with rawpy.imread(str(path)) as raw:
            mosaic = np.array(raw.raw_image_visible, dtype=np.float32)
            colors = np.array(raw.raw_colors_visible, dtype=np.int8)
            black = np.array(raw.black_level_per_channel, dtype=np.float32)
            white = float(raw.white_level)
            desc = raw.color_desc.decode("ascii", "replace")
            wb = np.array(raw.camera_whitebalance, dtype=np.float64)
            cm = np.array(raw.rgb_xyz_matrix, dtype=np.float64)[:3, :3]
            if not np.any(cm):
                cm = np.zeros((3, 3))
            n_colors = raw.num_colors
    except rawpy.LibRawFileUnsupportedError:
        raise UserError(str(path), "not a RAW file LibRaw can read",
                        hint="shots must be camera RAW (DNG, CR2, NEF, ARW, ...)") from None
    except (rawpy.LibRawIOError, rawpy.LibRawDataError) as exc:
        raise UserError(str(path), f"truncated or corrupt RAW file ({exc})",
                        hint="copy the file again from the camera card") from None
    except rawpy.LibRawError as exc:
        raise UserError(str(path), f"cannot decode RAW file ({type(exc).__name__}: {exc})") from None
    if mosaic.ndim != 2 or n_colors != 3 or mosaic.shape[0] < 4 or mosaic.shape[1] < 4:
        raise UserError(str(path), f"not a 3-colour Bayer RAW (colors {desc!r}, shape {mosaic.shape})")
    # LibRaw's colour indices point into color_desc (e.g. 'RGBG'); map them to R, G, B.
    lut = np.array(["RGB".index(ch) if ch in "RGB" else 1 for ch in desc[:4].ljust(4, "G")], dtype=np.int8)
    channel = lut[colors]
    saturated = mosaic >= white
    signal = mosaic - black[colors]
    wb3 = np.array([wb[0], wb[1], wb[2]]) if wb[:3].min() > 0 else np.ones(3)
    wb3 = wb3 / wb3[1]
    return RawFrame(signal_dn=signal, channel=channel, saturated=saturated, wb=wb3,
                    pattern=channel[:2, :2].copy(), white_dn=float(white - black.max()),
                    color_matrix=cm, path=path)


def superpixels(frame: RawFrame) -> tuple[np.ndarray, np.ndarray]:
    """Half-size linear RGB from 2x2 CFA quads (no interpolation), white balanced.

    Returns
    -------
    rgb : ndarray (rows // 2, cols // 2, 3) float32
        R, mean of the greens, B of each quad, times the white-balance multipliers. NaN where any
        photosite of the quad is saturated.
    saturated : ndarray (rows // 2, cols // 2) bool
    """
    h, w = (frame.shape[0] // 2) * 2, (frame.shape[1] // 2) * 2
    s = frame.signal_dn[:h, :w]
    out = np.zeros((h // 2, w // 2, 3), dtype=np.float32)
    count = np.zeros(3)
    for dy in range(2):
        for dx in range(2):
            c = int(frame.pattern[dy, dx])
            out[..., c] += s[dy::2, dx::2]
            count[c] += 1
    if np.any(count == 0):
        raise UserError(str(frame.path), f"the CFA pattern {frame.pattern.tolist()} lacks a colour")
    out /= count.astype(np.float32)
    out *= frame.wb.astype(np.float32)
    sat = frame.saturated[:h, :w]
    sat_q = sat[0::2, 0::2] | sat[0::2, 1::2] | sat[1::2, 0::2] | sat[1::2, 1::2]
    out[sat_q] = np.nan
    return out, sat_q


def full_green(frame: RawFrame) -> np.ndarray:
    """Full-resolution green (rows, cols) float32: the green photosites, interpolated at R and B sites.

    Normalised convolution with the [0 1 0; 1 4 1; 0 1 0] kernel (bilinear on the green quincunx),
    valid for any 2x2 CFA with two greens. Used for the silhouette: the green plane is the densest
    and the least noisy, and it keeps the edge free of the colour fringes that mixing bilinearly
    demosaiced R and B would add (measured on the sample session: centre bias 0.10 px with a
    demosaiced gray, 0.05 px with green). Saturated photosites and their neighbours are NaN.
    """
    import cv2

    k = np.array([[0, 1, 0], [1, 4, 1], [0, 1, 0]], dtype=np.float32)
    m = (frame.channel == 1).astype(np.float32)
    num = cv2.filter2D(frame.signal_dn * m, -1, k, borderType=cv2.BORDER_REFLECT)
    den = cv2.filter2D(m, -1, k, borderType=cv2.BORDER_REFLECT)
    green = num / np.maximum(den, np.float32(1e-6))
    if frame.saturated.any():
        sat = cv2.dilate(frame.saturated.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        green[sat] = np.nan
    return green


RGB_EXTENSIONS = {".tif", ".tiff", ".exr", ".png", ".jpg", ".jpeg"}


def _remosaic(rgb: np.ndarray, *, white: float, path: Path, wb=(1.0, 1.0, 1.0)) -> RawFrame:
    """A demosaiced RGB image laid out as an RGGB mosaic, so one pipeline serves RAW and RGB input.

    Each photosite keeps its own channel's value (2/3 of the data is set aside; the pipeline
    works on 2x2 quads and the green plane, which lose nothing here).
    """
    h, w = (rgb.shape[0] // 2) * 2, (rgb.shape[1] // 2) * 2
    rgb = rgb[:h, :w]
    channel = np.ones((h, w), np.int8)
    channel[0::2, 0::2] = 0
    channel[1::2, 1::2] = 2
    signal = np.take_along_axis(rgb, channel[..., None].astype(np.intp), axis=2)[..., 0].astype(np.float32)
    bad = ~np.isfinite(signal)
    saturated = (signal >= white) | bad
    signal = np.where(bad, np.float32(white), signal)
    return RawFrame(signal_dn=signal, channel=channel, saturated=saturated, wb=np.asarray(wb, dtype=np.float64),
                    pattern=channel[:2, :2].copy(), white_dn=float(white), color_matrix=np.zeros((3, 3)), path=path)


def load_frame(path: str | Path, *, allow_srgb: bool = False) -> tuple[RawFrame, list[str]]:
    """Decode a shot: camera RAW (rawpy), linear 16-bit/float TIFF, OpenEXR, or 8-bit sRGB with ``allow_srgb``.

    Returns the frame and warnings. Non-RAW input is taken as already white-balanced linear RGB.

    Raises
    ------
    UserError
        As :func:`load_raw`; for an 8-bit image without ``allow_srgb``; for an image that is not RGB.
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in RGB_EXTENSIONS:
        return load_raw(path), []
    if not path.is_file():
        raise UserError(str(path), "shot file is missing", hint="check the 'file' of this shot in session.toml")
    try:
        if ext == ".exr":
            import OpenEXR
            with OpenEXR.File(str(path)) as f:
                ch = {k: np.array(v.pixels) for k, v in f.channels().items()}
            grouped = next((ch[k] for k in ("RGB", "RGBA") if k in ch), None)
            img = grouped[..., :3] if grouped is not None else np.stack([ch[c] for c in "RGB"], axis=-1)
        elif ext in (".tif", ".tiff"):
            import tifffile
            img = tifffile.imread(str(path))
        else:
            import cv2
            img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise ValueError("unreadable image")
            img = img[..., 2::-1] if img.ndim == 3 else img
    except (KeyError, ValueError, OSError, RuntimeError) as exc:
        raise UserError(str(path), f"not a readable RGB image ({exc})") from None
    if img.ndim != 3 or img.shape[2] < 3:
        raise UserError(str(path), f"expected an RGB image, got shape {img.shape}")
    img = img[..., :3]
    warnings = []
    if img.dtype == np.uint8:
        if not allow_srgb:
            raise UserError(str(path), "8-bit image: its values are sRGB-encoded, not linear",
                            hint="shoot RAW; or pass --allow-srgb to decode it (with less dynamic range)")
        from calibrate.color import colour_science
        img = np.asarray(colour_science().cctf_decoding(img.astype(np.float64) / 255.0, function="sRGB")) * 65535.0
        warnings.append(f"{path}: 8-bit sRGB input decoded with the sRGB transfer function: 8 bits leave "
                        "little signal on the dark side; calibrate from RAW where you can")
        white = 65535.0 * 0.999
    elif img.dtype == np.uint16:
        white = 65535.0
    elif np.issubdtype(img.dtype, np.floating):
        finite = img[np.isfinite(img)]
        white = float(finite.max()) * 1.0001 + 1e-30 if finite.size else 1.0
    else:
        raise UserError(str(path), f"unsupported pixel type {img.dtype}, expected uint8, uint16 or float")
    return _remosaic(img.astype(np.float32), white=white, path=path), warnings
