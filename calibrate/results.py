"""What a calibration gives: per sphere and for the session, built once with their values (core).

Frozen: a step that adds to a result makes a new one (``dataclasses.replace``). Warnings are
:class:`calibrate.warnings.QaWarning` records; the collections are tuples.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.optics import PinholeCamera
from acquire.session import Session, SphereSpec
from calibrate.options import CalibrationOptions
from calibrate.profiles import BinnedSamples, FalloffFit, ThetaProfile
from calibrate.silhouette import SphereFit


@dataclass(frozen=True)
class SphereResult:
    spec: SphereSpec
    fit: SphereFit
    binned: BinnedSamples
    profile: ThetaProfile | None = None
    beta_apparent_rad: float = 0.0
    pixels_used: int = 0
    shots: tuple[str, ...] = ()
    warnings: tuple = ()                               # calibrate.warnings.QaWarning
    theta_measured_deg: tuple[float, float] = (math.nan, math.nan)
    image_preview: np.ndarray | None = None     # half-size gray of the silhouette shot, for the report
    group_binned: tuple = ()                           # per (turntable angle, light) group, when several
    fits: tuple = ()                                   # the silhouette fit of each group
    spread_rel: float | None = None                    # RMS relative spread between the groups' profiles
    polarization: object | None = None                 # calibrate.polarization.PolarizationCheck
    camera: PinholeCamera | None = None                # full-resolution intrinsics of the sphere's shots
    binned_tilt: BinnedSamples | None = None           # the same samples, phi bins split by tilt class
    preview_offset: tuple[int, int] = (0, 0)           # (row, col) of image_preview's first quad
    light_directions: int = 1                          # distinct light directions among its shots
    pixel_stride: int = 1                              # every n-th quad along each axis was sampled
    # the first group's sampled angles, for the report: {"origin_quad": (row, col), "stride": n, "theta_rad",
    # "phi_rad": (rows, cols) over its box of quads, every n-th; NaN where no quad was sampled}
    angle_map: dict | None = None


@dataclass(frozen=True)
class CalibrationResult:
    session: Session
    options: CalibrationOptions
    spheres: tuple[SphereResult, ...]
    falloff: FalloffFit
    falloff_alternatives: dict
    camera: PinholeCamera
    warnings: tuple = ()                               # calibrate.warnings.QaWarning
    waived_checks: tuple[dict, ...] = ()               # shot checks an option accepted (integrity)
    tiles: tuple = ()                                  # calibrate.tile.TileResult: the measured kappa = 0 rows
    # how the lit pole's gap was filled (calibrate.steps.material_pole_fills): {"fill": "material" | "line",
    # "spheres": ids filled from the medium, "note": one sentence}; empty where no sphere had a gap
    pole_fill: dict | None = None
    # the flat limit's theta shape from the fitted medium (calibrate.steps.material_flat_shape): {"source":
    # "material", "radius_mm", "theta_deg", "shape", "note"}; None where the slab's Ft cos(theta) is kept
    flat_shape: dict | None = None

    @property
    def channel_names(self) -> tuple[str, ...]:
        return {"gray": ("gray",), "luminance": ("Y",)}.get(self.options.channels, ("R", "G", "B"))
