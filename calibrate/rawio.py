"""RAW decoding to linear values (IO): black subtraction, saturation mask, white balance.

Works on LibRaw's visible mosaic directly (``raw_image_visible``), so nothing non-linear (gamma,
auto-brightness, colour conversion) can creep in: value = raw - black(channel), in DN.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from core.errors import UserError
from calibrate.color import colour_science
from calibrate.warnings import QaWarning


class _Windowed:
    """What a whole frame and a window of it share: ``origin`` and ``full_shape`` fields, a ``shape``."""

    @property
    def frame_shape(self) -> tuple[int, int]:
        """(rows, cols) of the whole frame this window was cut from."""
        return self.full_shape or self.shape

    def _slices(self, y0: int, y1: int, x0: int, x1: int) -> tuple[slice, slice]:
        """The array slices of rows y0..y1-1, columns x0..x1-1 given in whole-frame coordinates."""
        oy, ox = self.origin
        _check_window(y0 - oy, y1 - oy, x0 - ox, x1 - ox, self.shape)
        return slice(y0 - oy, y1 - oy), slice(x0 - ox, x1 - ox)


@dataclass(frozen=True)
class RawFrame(_Windowed):
    """One decoded RAW exposure, or a window of one.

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
    origin : (int, int)
        (row, column) of this window's top-left photosite in the whole frame; both even, so the
        CFA pattern is the whole frame's.
    full_shape : (int, int) or None
        (rows, cols) of the whole frame; None: this is the whole frame.
    """
    signal_dn: np.ndarray
    channel: np.ndarray
    saturated: np.ndarray
    wb: np.ndarray
    pattern: np.ndarray
    white_dn: float
    color_matrix: np.ndarray
    path: Path
    origin: tuple[int, int] = (0, 0)
    full_shape: tuple[int, int] | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.signal_dn.shape

    def crop(self, y0: int, y1: int, x0: int, x1: int) -> "RawFrame":
        """The window rows y0..y1-1, columns x0..x1-1 (whole-frame coordinates) of this frame, as views."""
        sl = self._slices(y0, y1, x0, x1)
        return replace(self, signal_dn=self.signal_dn[sl], channel=self.channel[sl], saturated=self.saturated[sl],
                       origin=(y0, x0), full_shape=self.frame_shape)


def _check_window(y0: int, y1: int, x0: int, x1: int, shape) -> None:
    if y0 % 2 or x0 % 2 or not (0 <= y0 < y1 <= shape[0]) or not (0 <= x0 < x1 <= shape[1]):
        raise ValueError(f"window rows {y0}..{y1}, columns {x0}..{x1}: expected an even top-left corner inside "
                         f"the {shape[1]}x{shape[0]} frame")


@dataclass(frozen=True)
class RawMosaic(_Windowed):
    """A decoded shot as its file holds it, before linearisation (uint16 photosites for a RAW).

    Two bytes a photosite where a :class:`RawFrame` takes six (float32 signal, channel, saturation):
    the pipeline holds these and linearises only the window about a sphere (:meth:`frame`).

    Attributes
    ----------
    mosaic : ndarray (rows, cols) uint16 or float32
    black_dn : ndarray (2, 2) float32
        Black level of each position of the 2x2 CFA tile at the top-left.
    white_level : float
        Value at or above which a photosite is saturated.
    pattern, wb, color_matrix, path
        As in :class:`RawFrame`.
    """
    mosaic: np.ndarray
    black_dn: np.ndarray
    white_level: float
    pattern: np.ndarray
    wb: np.ndarray
    color_matrix: np.ndarray
    path: Path
    origin: tuple[int, int] = (0, 0)
    full_shape: tuple[int, int] | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.mosaic.shape

    def saturated_count(self) -> int:
        """Photosites at or above the white level."""
        return int(np.count_nonzero(self.mosaic >= self.white_level))

    def window(self, y0: int, y1: int, x0: int, x1: int) -> "RawMosaic":
        """A copy of rows y0..y1-1, columns x0..x1-1 (whole-frame coordinates), so the rest can be freed."""
        return replace(self, mosaic=self.mosaic[self._slices(y0, y1, x0, x1)].copy(), origin=(y0, x0),
                       full_shape=self.frame_shape)

    def frame(self, window: tuple[int, int, int, int] | None = None) -> RawFrame:
        """The linear :class:`RawFrame` of all of it, or of ``window`` = (y0, y1, x0, x1), ends exclusive,
        in whole-frame coordinates."""
        oy, ox = self.origin
        rows, cols = self.shape
        y0, y1, x0, x1 = window if window is not None else (oy, oy + rows, ox, ox + cols)
        m = self.mosaic[self._slices(y0, y1, x0, x1)]
        signal = m.astype(np.float32)
        for dy in range(2):
            for dx in range(2):
                if self.black_dn[dy, dx]:
                    signal[dy::2, dx::2] -= self.black_dn[dy, dx]
        h, w = signal.shape
        channel = np.tile(self.pattern, ((h + 1) // 2, (w + 1) // 2))[:h, :w]
        whole = (y1 - y0, x1 - x0) == self.frame_shape
        return RawFrame(signal_dn=signal, channel=channel, saturated=m >= self.white_level, wb=self.wb,
                        pattern=self.pattern, white_dn=float(self.white_level - self.black_dn.max()),
                        color_matrix=self.color_matrix, path=self.path, origin=(y0, x0),
                        full_shape=None if whole else self.frame_shape)


def open_raw(path: str | Path) -> RawMosaic:
    """Decode a camera RAW file (anything LibRaw reads) without modifying it; see :func:`load_raw`.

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
            mosaic = np.array(raw.raw_image_visible)
            # the CFA tile at the visible area's corner; raw_colors_visible would tile it over the
            # whole frame first (a 24 MP array per shot, 25 ms)
            tile = raw.raw_pattern
            margins = (raw.sizes.top_margin, raw.sizes.left_margin)
            black = np.array(raw.black_level_per_channel, dtype=np.float32)
            white = float(raw.white_level)
            # a LinearizationTable (LibRaw's curve, applied on decode) may top out below WhiteLevel (the
            # Blackmagic Pocket 4K: 65472 < 65535): its last value is where the photosite clipped
            curve = np.asarray(raw.tone_curve)
            if curve.size and 0 < float(curve.max()) < white:
                white = float(curve.max())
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
    if mosaic.ndim != 2 or n_colors != 3 or mosaic.shape[0] < 4 or mosaic.shape[1] < 4 or tile is None \
            or np.shape(tile) != (2, 2):
        raise UserError(str(path), f"not a 3-colour 2x2 Bayer RAW (colors {desc!r}, CFA tile "
                        f"{None if tile is None else np.shape(tile)}, shape {mosaic.shape})")
    check_levels(path, black, white)
    colors = np.roll(np.asarray(tile, dtype=np.int8), (-margins[0], -margins[1]), axis=(0, 1))
    # LibRaw's colour indices point into color_desc (e.g. 'RGBG'); map them to R, G, B.
    lut = np.array(["RGB".index(ch) if ch in "RGB" else 1 for ch in desc[:4].ljust(4, "G")], dtype=np.int8)
    pattern = lut[colors]
    wb3 = np.array([wb[0], wb[1], wb[2]]) if wb[:3].min() > 0 else np.ones(3)
    wb3 = wb3 / wb3[1]
    return RawMosaic(mosaic=mosaic, black_dn=black[colors], white_level=white, pattern=pattern, wb=wb3,
                     color_matrix=cm, path=path)


def load_raw(path: str | Path) -> RawFrame:
    """Decode a camera RAW file (anything LibRaw reads) without modifying it, the whole frame linearised.

    Raises
    ------
    UserError
        Missing file, not a RAW file, truncated or corrupt data, or a non-Bayer sensor.
    """
    return open_raw(path).frame()


#: variance of an R or B value resampled at the quad centre (``superpixels(centre_rb=True)``) over
#: its photosite's: 3/4, 1/4 bilinear weights along each axis, (9^2 + 3^2 + 3^2 + 1) / 16^2. The mean
#: over a region holds each photosite with total weight 1, so its variance is the photosites' / n:
#: the resampled values' scatter understates it by this factor.
CENTRED_VARIANCE = 100.0 / 256.0


def superpixels(frame: RawFrame, *, centre_rb: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Half-size linear RGB of the 2x2 CFA quads, white balanced.

    The greens of a quad average to its centre. Its R and B photosites sit half a pixel off it
    in each direction (R up-left, B down-right for RGGB). With ``centre_rb`` each is resampled at
    the centre, bilinearly with the next quad's on the far side (weights 3/4, 1/4 along each axis):
    taken as they are, they put the R and B profiles half a pixel out along the sphere's radius (on
    the sample session, per-channel rows 1.4-1.8 % off against G's 0.3-0.7 %; centred, 0.4-0.9 %).
    The gray mean does not need it (the two offsets cancel; centred, its rows were no better), and
    the resampling correlates neighbouring quads (see ``CENTRED_VARIANCE``).

    Returns
    -------
    rgb : ndarray (rows // 2, cols // 2, 3) float32
        R, mean of the greens, B of each quad (at its centre with ``centre_rb``), times the
        white-balance multipliers. NaN where any photosite used is saturated.
    saturated : ndarray (rows // 2, cols // 2) bool
    """
    h, w = (frame.shape[0] // 2) * 2, (frame.shape[1] // 2) * 2
    s = frame.signal_dn[:h, :w]
    out = np.empty((h // 2, w // 2, 3), dtype=np.float32)
    sites = {c: [(dy, dx) for dy in range(2) for dx in range(2) if frame.pattern[dy, dx] == c] for c in range(3)}
    if any(not v for v in sites.values()):
        raise UserError(str(frame.path), f"the CFA pattern {frame.pattern.tolist()} lacks a colour")
    sat = frame.saturated[:h, :w]
    for c, where in sites.items():          # one pass per channel: scale (white balance / count) folded in
        scale = np.float32(frame.wb[c] / len(where))
        plane = out[..., c]
        dy, dx = where[0]
        np.multiply(s[dy::2, dx::2], scale, out=plane)
        for dy, dx in where[1:]:
            plane += s[dy::2, dx::2] * scale
        if centre_rb and len(where) == 1:
            plane[sat[dy::2, dx::2]] = np.nan       # before resampling, so a clipped photosite spreads
            _to_quad_centre(plane, dy, dx)
    sat_q = sat[0::2, 0::2] | sat[0::2, 1::2] | sat[1::2, 0::2] | sat[1::2, 1::2]
    if centre_rb:
        sat_q |= np.isnan(out[..., 0]) | np.isnan(out[..., 2])
    out[sat_q] = np.nan
    return out, sat_q


def _to_quad_centre(plane: np.ndarray, dy: int, dx: int) -> None:
    """Resample, in place, a plane of one photosite per quad at quad position (dy, dx) to the quad centres.

    The photosite sits a quarter quad from the centre along each axis, so the centre value is
    3/4 of it plus 1/4 of the next quad's towards the centre (the edge quads use their own).
    """
    for axis, d in ((0, dy), (1, dx)):
        p = np.moveaxis(plane, axis, 0)
        if p.shape[0] < 2:
            continue
        # (the right-hand side is evaluated whole before the assignment)
        if d == 0:                                   # the centre lies towards +axis
            p[:-1] = np.float32(0.75) * p[:-1] + np.float32(0.25) * p[1:]
        else:
            p[1:] = np.float32(0.75) * p[1:] + np.float32(0.25) * p[:-1]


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
    is_green = frame.channel == 1
    sm = np.multiply(frame.signal_dn, is_green, dtype=np.float32)
    greens = frame.pattern == 1
    h, w = frame.shape
    if greens[0, 0] == greens[1, 1] and greens.sum() == 2 and h >= 3 and w >= 3:
        # Bayer: every site has weight 4 (its own green, or four green neighbours) except in the
        # outermost rows and columns, where the mirrored neighbour is the site itself; those are
        # redone from 3-pixel strips (whose outer edge mirrors as the whole image's does)
        green = cv2.filter2D(sm, -1, k, borderType=cv2.BORDER_REFLECT)
        green *= np.float32(0.25)
        for rows, cols, edge in (((0, 3), None, (0, None)), ((h - 3, h), None, (-1, None)),
                                 (None, (0, 3), (None, 0)), (None, (w - 3, w), (None, -1))):
            sl = (slice(*rows) if rows else slice(None), slice(*cols) if cols else slice(None))
            num = cv2.filter2D(np.ascontiguousarray(sm[sl]), -1, k, borderType=cv2.BORDER_REFLECT)
            den = cv2.filter2D(is_green[sl].astype(np.float32), -1, k, borderType=cv2.BORDER_REFLECT)
            part = num / np.maximum(den, np.float32(1e-6))
            if edge[0] is not None:
                green[edge[0]] = part[edge[0]]
            else:
                green[:, edge[1]] = part[:, edge[1]]
    else:
        num = cv2.filter2D(sm, -1, k, borderType=cv2.BORDER_REFLECT)
        den = cv2.filter2D(is_green.astype(np.float32), -1, k, borderType=cv2.BORDER_REFLECT)
        green = num / np.maximum(den, np.float32(1e-6))
    if frame.saturated.any():
        sat = cv2.dilate(frame.saturated.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        green[sat] = np.nan
    return green


RGB_EXTENSIONS = {".tif", ".tiff", ".exr", ".png", ".jpg", ".jpeg"}


def _remosaic(rgb: np.ndarray, *, white: float, path: Path, wb=(1.0, 1.0, 1.0)) -> RawMosaic:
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
    signal[~np.isfinite(signal)] = np.float32(white)          # NaN and Inf read as saturated
    return RawMosaic(mosaic=signal, black_dn=np.zeros((2, 2), np.float32), white_level=float(np.float32(white)),
                     pattern=channel[:2, :2].copy(), wb=np.asarray(wb, dtype=np.float64),
                     color_matrix=np.zeros((3, 3)), path=path)


#: The most pixels a shot may claim (200 MP, above any camera's single frame): checked from the file's
#: header before any pixel is read, so a corrupt or hostile header cannot ask for tens of GB.
MAX_SHOT_PIXELS = 200_000_000


def image_header_size(path: Path) -> tuple[int, int] | None:
    """(width, height) that a TIFF or EXR file's header claims, read without its pixels; None for
    other formats (OpenCV has its own limit, LibRaw too)."""
    ext = path.suffix.lower()
    try:
        if ext == ".exr":
            import OpenEXR
            with OpenEXR.File(str(path), header_only=True) as f:
                (x0, y0), (x1, y1) = (tuple(int(v) for v in c) for c in f.header()["dataWindow"])
            return x1 - x0 + 1, y1 - y0 + 1
        if ext in (".tif", ".tiff"):
            import tifffile
            with tifffile.TiffFile(str(path)) as tif:
                page = tif.pages.first
                return int(page.imagewidth), int(page.imagelength)
    except (KeyError, ValueError, OSError, RuntimeError, IndexError, TypeError) as exc:
        raise UserError(str(path), f"not a readable image header ({exc})") from None
    return None


def check_image_size(path: Path, max_pixels: int = MAX_SHOT_PIXELS) -> None:
    """Refuse an image whose header claims more than ``max_pixels`` (before anything is allocated)."""
    size = image_header_size(path)
    if size is None:
        return
    w, h = size
    if w < 1 or h < 1 or w * h > max_pixels:
        raise UserError(str(path), f"the header claims {w} x {h} px ({w * h / 1e6:.0f} MP; at most "
                        f"{max_pixels / 1e6:.0f} MP are read)", hint="the file is corrupt or not a shot of this rig")


def load_frame(path: str | Path, *, allow_srgb: bool = False,
               allow_nonfinite: bool = False) -> tuple[RawFrame, list[QaWarning]]:
    """Decode a shot: camera RAW (rawpy), linear 16-bit/float TIFF, OpenEXR, or 8-bit sRGB with ``allow_srgb``.

    Returns the whole frame, linearised, and warnings; see :func:`open_frame`.
    """
    mosaic, warnings = open_frame(path, allow_srgb=allow_srgb, allow_nonfinite=allow_nonfinite)
    return mosaic.frame(), warnings


def open_frame(path: str | Path, *, allow_srgb: bool = False,
               allow_nonfinite: bool = False) -> tuple[RawMosaic, list[QaWarning]]:
    """Decode a shot, not yet linearised: camera RAW (rawpy), linear 16-bit/float TIFF, OpenEXR, or 8-bit sRGB.

    Returns the mosaic and warnings. Non-RAW input is taken as already white-balanced linear RGB.

    Raises
    ------
    UserError
        As :func:`load_raw`; for an 8-bit image without ``allow_srgb``; for an image that is not RGB.
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in RGB_EXTENSIONS:
        return open_raw(path), []
    if not path.is_file():
        raise UserError(str(path), "shot file is missing", hint="check the 'file' of this shot in session.toml")
    check_image_size(path)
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
        img = np.asarray(colour_science().cctf_decoding(img.astype(np.float64) / 255.0, function="sRGB")) * 65535.0
        warnings.append(QaWarning(code="srgb_input", where=str(path),
                                  message=f"{path}: 8-bit sRGB input decoded with the sRGB transfer function: 8 bits "
                                          "leave little signal on the dark side; calibrate from RAW where you can"))
        white = 65535.0 * 0.999
    elif img.dtype == np.uint16:
        white = 65535.0
    elif np.issubdtype(img.dtype, np.floating):
        if allow_nonfinite:
            warnings += nonfinite_note(path, img)
        else:
            check_finite(path, img)
        finite = img[np.isfinite(img)]
        white = float(finite.max()) * 1.0001 + 1e-30 if finite.size else 1.0
    else:
        raise UserError(str(path), f"unsupported pixel type {img.dtype}, expected uint8, uint16 or float")
    return _remosaic(img.astype(np.float32), white=white, path=path), warnings


# --------------------------------------------------------------------------- what a shot says of itself
@dataclass(frozen=True)
class ShotMetadata:
    """What a shot file says of itself, read from its header (no pixels decoded).

    ``exposure_s`` and ``iso`` are None where the file does not say (LibRaw reports 0; RGB images).
    """
    path: Path
    width_px: int
    height_px: int
    exposure_s: float | None = None
    iso: float | None = None


def shot_metadata(path: str | Path) -> ShotMetadata:
    """The size, ExposureTime and ISO a RAW's metadata (via LibRaw) or an RGB image's header hold.

    Raises
    ------
    UserError
        A file LibRaw or the image reader cannot open.
    """
    import math

    path = Path(path)
    size = image_header_size(path) if path.suffix.lower() in RGB_EXTENSIONS else None
    if path.suffix.lower() in RGB_EXTENSIONS:
        return ShotMetadata(path, *(size or (0, 0)))
    tiff = _tiff_metadata(path)
    if tiff is not None:
        return tiff
    import rawpy
    try:
        with rawpy.imread(str(path)) as raw:
            other, sizes = raw.other, raw.sizes
    except rawpy.LibRawError as exc:
        raise UserError(str(path), f"not a RAW file LibRaw can read ({type(exc).__name__}: {exc})",
                        hint="copy the file again from the camera card") from None

    def known(v) -> float | None:
        v = float(v)
        return v if math.isfinite(v) and v > 0 else None
    return ShotMetadata(path, int(sizes.width), int(sizes.height), known(other.shutter_speed), known(other.iso_speed))


def _tiff_metadata(path: Path) -> ShotMetadata | None:
    """ExposureTime and ISO from the IFDs of a TIFF-structured RAW (DNG, CR2, NEF, ARW, ...), read
    with tifffile: about 0.6 ms a file where LibRaw's open reads far more of it (20 ms on a 5.7 MB
    DNG, growing with the file). None where the file is not a TIFF or tifffile cannot parse it (LibRaw
    is asked then). Agrees with LibRaw on the sample DNGs and the Canon DNG in shared/realdata."""
    import math
    import tifffile

    try:
        with open(path, "rb") as fh:
            if fh.read(4) not in (b"II*\0", b"MM\0*"):
                return None
        with tifffile.TiffFile(str(path)) as tif:
            page = tif.pages.first
            exif = page.tags.get(34665)
            exif = exif.value if exif is not None and isinstance(exif.value, dict) else {}
            exposure = exif.get("ExposureTime")
            if exposure is None and page.tags.get(33434) is not None:
                exposure = page.tags.get(33434).value
            iso = exif.get("ISOSpeedRatings", exif.get("PhotographicSensitivity"))
            width, height = int(page.imagewidth), int(page.imagelength)
    except Exception:  # noqa: BLE001 - tifffile raises many types for odd maker files: ask LibRaw
        return None

    def seconds(v) -> float | None:
        try:
            t = v[0] / v[1] if isinstance(v, (tuple, list)) else float(v)
        except (TypeError, ValueError, ZeroDivisionError, IndexError):
            return None
        return t if math.isfinite(t) and t > 0 else None

    def number(v) -> float | None:
        if isinstance(v, (tuple, list)):
            v = v[0] if v else None
        try:
            f = float(v)
        except (TypeError, ValueError):
            return None
        return f if math.isfinite(f) and f > 0 else None
    return ShotMetadata(path, width, height, seconds(exposure), number(iso))


def check_levels(path: Path, black, white: float) -> None:
    """Refuse a RAW whose black level reaches its white level: no photosite could hold a signal."""
    top = float(np.max(black)) if np.size(black) else 0.0
    if not (np.isfinite(top) and np.isfinite(white)) or top >= white:
        raise UserError(str(path), f"BlackLevel {top:g} is not below WhiteLevel {white:g}: no signal can be "
                        "measured", hint="the file's metadata is damaged; copy it again from the camera card")


NONFINITE_FLAG = "--accept-nonfinite-pixels"


def nonfinite_note(path: Path, img: np.ndarray) -> list[QaWarning]:
    """With :data:`NONFINITE_FLAG`: NaN and Inf are read as saturated (left out), and said so."""
    bad = int(img.size - np.count_nonzero(np.isfinite(img)))
    return [QaWarning(code="nonfinite_pixels", where=str(path), value=bad, message=f"{path}: {bad} NaN or Inf values "
                      f"read as saturated and left out (accepted by {NONFINITE_FLAG})")] if bad else []


def check_finite(path: Path, img: np.ndarray) -> None:
    """Refuse a float image holding NaN or Inf (a linear shot has neither; clipping is a finite value)."""
    bad = int(img.size - np.count_nonzero(np.isfinite(img)))
    if bad:
        raise UserError(str(path), f"{bad} NaN or Inf values among {img.size} (expected finite linear values)",
                        hint=f"export the image again from the RAW converter (or pass {NONFINITE_FLAG} to "
                             "leave them out as saturated)")
