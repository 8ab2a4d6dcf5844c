"""The settings of a calibration run (``calibrate``'s flags), below every step that reads them (core)."""
from __future__ import annotations

from dataclasses import dataclass

CHANNELS = ("gray", "luminance", "rgb")
#: How the lit pole's gap (theta below the first measured bin: one light at 90 deg never sees it near the
#: normal) is filled (``calibrate --pole-fill``): "material", the mean of the fitted medium's row
#: (calibrate.material, the Monte Carlo surrogate) scaled to the measured bins nearest the gap and the line in
#: cos(theta) through them, where that medium explains every row (calibrate.steps.material_pole_fills);
#: "line", the line (calibrate.profiles.pole_fill_line) alone everywhere.
POLE_FILLS = ("material", "line")


@dataclass(frozen=True)
class CalibrationOptions:
    """Settings of a calibration run (the CLI's flags).

    channels : "gray" (mean of R, G, B, as the paper), "luminance" (CIE Y from the camera's colour
        matrix, via colour-science) or "rgb" (one profile per channel).
    allow_srgb : accept 8-bit sRGB images (decoded with the sRGB transfer function, with a warning).
    fast : fit the silhouette on the half-size green plane instead of the full-resolution one.
    view_model : "gaussian" (paper), "fresnel" (dielectric exit transmittance) or "auto" (the one
        whose fit leaves the smaller residual; both are reported).
    theta_bin_deg, phi_bin_deg : bin widths.
    phi_max_deg : bins seen more obliquely than this are not used (V is small there and the
        correction amplifies every error).
    edge_margin_px : pixels within this distance (full-resolution px) of the silhouette are excluded:
        their 2x2 quad straddles the edge.
    limb_eta : refractive index of the limb model for the silhouette's bias correction (None: off).
    pixel_stride : sample every n-th quad along each axis of a sphere (1: all; 2: a quarter, faster;
        0: auto, every quad up to about AUTO_STRIDE_QUADS quads in the sphere's box, a stride beyond).
    workers : spheres calibrated at once, in threads (0: one per CPU core, at most 4; 1: one at a time).
        The results do not depend on it.
    per_channel_falloff : with channels "rgb", correct each channel with its own fit of the view model
        where the channels differ by more than 3 standard errors (the per-channel fits are reported
        either way; see calibrate.profiles.adopt_per_channel for why this is off by default).
    pole_fill : how the lit pole's gap (one light never sees it near the normal) is filled: "material"
        (the fitted medium's row, where it explains every row; else the line) or "line" (the line in
        cos(theta) always); see POLE_FILLS. With "material" and every sphere's pole photographed (a light
        sweep) the flat limit's theta shape also comes from that medium (calibrate.steps.material_flat_shape);
        "line" keeps the slab's Ft(theta) cos(theta) there too.
    """
    channels: str = "gray"
    view_model: str = "auto"
    theta_bin_deg: float = 1.0
    phi_bin_deg: float = 2.0
    phi_max_deg: float = 80.0
    edge_margin_px: float = 2.5
    min_count: int = 3
    min_count_fit: int = 3
    limb_eta: float | None = 1.44
    clip_limit: float = 0.005
    prefer_normal_deg: float | None = 30.0
    near_normal_deg: float = 25.0
    leak_limit: float = 0.01
    light_disagreement_limit_deg: float = 1.0
    check_polarization: bool = False
    allow_srgb: bool = False
    fast: bool = False
    pixel_stride: int = 0
    workers: int = 0
    per_channel_falloff: bool = False
    accept_metadata_mismatch: bool = False
    accept_changed_files: bool = False
    accept_nonfinite_pixels: bool = False
    pole_fill: str = "material"

    def __post_init__(self):
        if not (isinstance(self.pixel_stride, int) and 0 <= self.pixel_stride <= 16):
            raise ValueError(f"pixel_stride: expected an integer 0..16, got {self.pixel_stride!r}")
        if not (isinstance(self.workers, int) and self.workers >= 0):
            raise ValueError(f"workers: expected an integer >= 0, got {self.workers!r}")
        if self.pole_fill not in POLE_FILLS:
            raise ValueError(f"pole_fill: expected one of {', '.join(POLE_FILLS)}, got {self.pole_fill!r}")
        if self.channels not in CHANNELS:
            raise ValueError(f"channels: expected one of {', '.join(CHANNELS)}, got {self.channels!r}")
        if self.view_model not in ("auto", "gaussian", "fresnel", "fresnel-tilt", "paper"):
            raise ValueError(f"view_model: expected auto, gaussian, fresnel, fresnel-tilt or paper, "
                             f"got {self.view_model!r}")
