"""The view-falloff models V(phi): one frozen type per model, in one registry (pure numbers).

The calibration fits V (``calibrate.profiles``), the LUT stores it (``lut.json``'s and
``summary.json``'s ``view_falloff``, docs/FORMATS.md), the shaders bake it in (``lut.shaders``) and
the simulator renders with it (``core.radiance``). Each model here is the one implementation of:

- :meth:`Falloff.evaluate` ``(phi_rad, tilt=None)``: V in numpy, the calibration's formula;
- :meth:`Falloff.evaluate_cos` ``(cos_phi, tilt=None)``: the same V from ``cos phi``, written as the
  shader writes it (``lut.shaders.view_falloff_reference``, what the GPU is tested against);
- :meth:`Falloff.to_mapping` / :func:`from_mapping`: the file form ``{"model": ..., params...}``,
  with the one validation of it (:class:`FalloffError`: a :class:`core.errors.UserError` naming the
  file, the key and what was expected);
- :meth:`Falloff.describe`: the parameters in one line;
- :meth:`Falloff.shader_constants` and :meth:`Falloff.shader_body`: its GLSL / HLSL text.

Models (``phi``: the angle between the normal and the view, radians; degrees only in ``c_deg``):

- ``{"model": "gaussian", "c_deg", "a"}``: the paper's ``a + exp(-phi^2 / c^2)``, phi and c in
  degrees (section 3.3; the paper's numbers: ``c = PAPER_C_DEG``, ``a = 0``);
- ``{"model": "fresnel", "eta"}``: the exit Fresnel transmittance of a dielectric, ``T(phi) / T(0)``;
- ``{"model": "fresnel-tilt", "eta", "b2", "b4"}``: that times ``exp(tilt (b2 phi^2 + b4 phi^4))``,
  ``tilt`` the cosine of the azimuth between the light's and the view's tangential directions
  (+1 when the view tilts towards the light; 0 where not given);
- ``{"model": "none"}``: V = 1;
- any but ``none`` with ``"per_channel": {"R": {...}, "G": {...}, "B": {...}}`` (each the model's
  parameters for one channel; the scalar keys beside it the channel-averaged fit):
  :class:`PerChannelFalloff`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from core.errors import UserError
from core.fresnel import fresnel_transmittance

#: The paper's Gaussian width (section 3.3: y = a + exp(-x^2 / c^2), a = 0, c = 93.32 deg).
PAPER_C_DEG = 93.32
#: The channels of a per-channel falloff, in order.
CHANNELS = ("R", "G", "B")
#: Keys of a summary's view_falloff that describe the fit, not the model (dropped when read).
STATISTICS = ("rms_log", "paper_c_deg", "residual_by_phi", "alternatives", "channel_spread_sigma")
#: The shader constants' name prefixes of the falloff parameters (per channel: one per R, G, B).
SHADER_PREFIXES = ("CDRF_FALLOFF_", "CDRF_FRESNEL_", "CDRF_TILT_")


class FalloffError(UserError, ValueError):
    """A view-falloff mapping that is not one of the models: ``where: key '...': what``.

    Also a ValueError, which the shader snippets have always raised for a bad ``lut_meta``."""


class FalloffKeyError(FalloffError, KeyError):
    """A model parameter missing from the mapping (also a KeyError, as the shader snippets raised)."""

    def __str__(self) -> str:                       # KeyError would quote the message
        return self.message()


def float_literal(x: float) -> str:
    """A float literal both GLSL and HLSL read as the same float32 (9 significant digits)."""
    if not math.isfinite(x):
        raise ValueError(f"non-finite shader constant {x!r}")
    text = format(float(x), ".9g")
    if "e" not in text and "." not in text:
        text += ".0"
    return text


def _phi_squared_from_cos(cos_phi: np.ndarray) -> np.ndarray:
    return np.arccos(np.clip(cos_phi, 0.0, 1.0)) ** 2


@dataclass(frozen=True)
class Falloff:
    """A view-falloff model (base of the registry's types; see the module's docstring)."""

    model: ClassVar[str] = ""
    #: the parameters, in file order
    PARAMETERS: ClassVar[tuple[str, ...]] = ()

    @property
    def per_channel(self) -> bool:
        return False

    def parameters(self) -> dict:
        """name -> value of the model's parameters, in file order."""
        return {name: getattr(self, name) for name in self.PARAMETERS}

    def to_mapping(self) -> dict:
        """The file form (``summary.json`` / ``lut.json``'s ``view_falloff``), keys in file order."""
        return {"model": self.model, **self.parameters()}

    def channels(self, n_channels: int) -> list["Falloff"]:
        """One model per channel of ``n_channels``-channel data: this one for each."""
        return [self] * n_channels

    def evaluate(self, phi_rad, tilt=None) -> np.ndarray:
        raise NotImplementedError

    def evaluate_cos(self, cos_phi, tilt=None) -> np.ndarray:
        raise NotImplementedError

    def describe(self) -> str:
        """The parameters in one line (``eta=1.414``; empty for none)."""
        return ", ".join(f"{k}={v:.4g}" for k, v in self.parameters().items())

    def header_text(self) -> str:
        """The parameters for a shader's header (``c = 93.3 deg, a = 0``)."""
        raise NotImplementedError

    # ---- shader text
    def shader_constants(self, key: str = "view_falloff", suffix: str = "") -> list[tuple[str, str, str]]:
        """The constants its snippet bakes in, ``(name, literal, comment)``; ``suffix`` ends each
        name (``_R``), ``key`` names it in errors."""
        return []

    @staticmethod
    def shader_body(names: set, vec: str) -> list[str]:
        """The body of ``cdrf_view_falloff`` after ``float cos_phi = dot(n, v);`` (``vec``: vec3 or float3)."""
        return ["    return 1.0;"]

    @property
    def uses_fresnel(self) -> bool:
        """Whether the snippet needs ``cdrf_fresnel_t``."""
        return False


@dataclass(frozen=True)
class GaussianFalloff(Falloff):
    """The paper's ``V = a + exp(-phi^2 / c^2)`` (phi and c in degrees)."""
    c_deg: float = PAPER_C_DEG
    a: float = 0.0
    model: ClassVar[str] = "gaussian"
    PARAMETERS: ClassVar[tuple[str, ...]] = ("c_deg", "a")

    def evaluate(self, phi_rad, tilt=None) -> np.ndarray:
        phi_deg = np.degrees(np.asarray(phi_rad, dtype=np.float64))
        return self.a + np.exp(-(phi_deg / self.c_deg) ** 2)

    def evaluate_cos(self, cos_phi, tilt=None) -> np.ndarray:
        phi = np.arccos(np.clip(np.asarray(cos_phi, dtype=np.float64), 0.0, 1.0))
        c = math.radians(float(self.c_deg))
        return np.exp(-(phi * phi) / (c * c)) + float(self.a)

    def header_text(self) -> str:
        return f"c = {float(self.c_deg):g} deg, a = {float(self.a):g}"

    def shader_constants(self, key: str = "view_falloff", suffix: str = "") -> list[tuple[str, str, str]]:
        tag = f"{suffix[1:]}: " if suffix else ""
        c_deg, a = float(self.c_deg), float(self.a)
        return [(f"CDRF_FALLOFF_C_RAD{suffix}", float_literal(math.radians(c_deg)), f"{tag}c = {c_deg:g} deg"),
                (f"CDRF_FALLOFF_A{suffix}", float_literal(a), f"{tag}offset a")]

    @staticmethod
    def shader_body(names: set, vec: str) -> list[str]:
        return ["    float phi2 = cdrf_angle_squared(clamp(cos_phi, 0.0, 1.0));  // phi^2, rad^2",
                "    return exp(-phi2 / (CDRF_FALLOFF_C_RAD * CDRF_FALLOFF_C_RAD)) + CDRF_FALLOFF_A;"]


@dataclass(frozen=True)
class FresnelFalloff(Falloff):
    """The exit Fresnel transmittance of a dielectric of index ``eta``, ``T(phi) / T(0)`` (unpolarised)."""
    eta: float = 1.44
    model: ClassVar[str] = "fresnel"
    PARAMETERS: ClassVar[tuple[str, ...]] = ("eta",)

    def evaluate(self, phi_rad, tilt=None) -> np.ndarray:
        return (fresnel_transmittance(np.cos(np.asarray(phi_rad, dtype=np.float64)), self.eta)
                / fresnel_transmittance(1.0, self.eta))

    def evaluate_cos(self, cos_phi, tilt=None) -> np.ndarray:
        eta = float(self.eta)
        return fresnel_transmittance(np.asarray(cos_phi, dtype=np.float64), eta) / fresnel_transmittance(1.0, eta)

    def header_text(self) -> str:
        return f"eta = {float(self.eta):g}"

    @property
    def uses_fresnel(self) -> bool:
        return True

    def shader_constants(self, key: str = "view_falloff", suffix: str = "") -> list[tuple[str, str, str]]:
        tag = f"{suffix[1:]}: " if suffix else ""
        eta = float(self.eta)
        return [(f"CDRF_FRESNEL_ETA{suffix}", float_literal(eta), f"{tag}refractive index of the exit Fresnel law"),
                (f"CDRF_FRESNEL_T_NORMAL{suffix}", float_literal(float(fresnel_transmittance(1.0, eta))),
                 f"{tag}T(phi = 0), normalises V to 1")]

    @staticmethod
    def shader_body(names: set, vec: str) -> list[str]:
        return ["    return cdrf_fresnel_t(cos_phi) / CDRF_FRESNEL_T_NORMAL;"]


@dataclass(frozen=True)
class FresnelTiltFalloff(FresnelFalloff):
    """Fresnel times ``exp(tilt (b2 phi^2 + b4 phi^4))`` (phi in radians): V depends on the view's
    tilt towards (+1) or away (-1) from the light, so it is no longer a function of phi alone."""
    b2: float = 0.0
    b4: float = 0.0
    model: ClassVar[str] = "fresnel-tilt"
    PARAMETERS: ClassVar[tuple[str, ...]] = ("eta", "b2", "b4")

    def tilt_factor(self, phi_rad, tilt) -> np.ndarray:
        """``exp(tilt (b2 phi^2 + b4 phi^4))``."""
        p2 = np.asarray(phi_rad, dtype=np.float64) ** 2
        return np.exp(np.asarray(tilt, dtype=np.float64) * (self.b2 * p2 + self.b4 * p2 * p2))

    def evaluate(self, phi_rad, tilt=None) -> np.ndarray:
        t = np.zeros_like(np.asarray(phi_rad, dtype=np.float64)) if tilt is None else tilt
        return FresnelFalloff.evaluate(self, phi_rad) * self.tilt_factor(phi_rad, t)

    def evaluate_cos(self, cos_phi, tilt=None) -> np.ndarray:
        cos_phi = np.asarray(cos_phi, dtype=np.float64)
        v = FresnelFalloff.evaluate_cos(self, cos_phi)
        p2 = _phi_squared_from_cos(cos_phi)
        t = np.zeros_like(cos_phi) if tilt is None else np.asarray(tilt, dtype=np.float64)
        return v * np.exp(t * (float(self.b2) * p2 + float(self.b4) * p2 * p2))

    def header_text(self) -> str:
        return f"eta = {float(self.eta):g}, b2 = {float(self.b2):g}, b4 = {float(self.b4):g}"

    def shader_constants(self, key: str = "view_falloff", suffix: str = "") -> list[tuple[str, str, str]]:
        tag = f"{suffix[1:]}: " if suffix else ""
        return super().shader_constants(key, suffix) + [
            (f"CDRF_TILT_QUADRATIC{suffix}", float_literal(float(self.b2)), f"{tag}tilt term, phi^2 (rad^2)"),
            (f"CDRF_TILT_QUARTIC{suffix}", float_literal(float(self.b4)), f"{tag}tilt term, phi^4 (rad^4)")]

    @staticmethod
    def shader_body(names: set, vec: str) -> list[str]:
        return [f"    {vec} lt = l - dot(n, l) * n;",
                f"    {vec} vt = v - cos_phi * n;",
                "    float d = sqrt(dot(lt, lt) * dot(vt, vt));",
                "    float tilt = d > 1e-9 ? dot(lt, vt) / d : 0.0;  // +1: the view tilts towards the light",
                "    float p2 = cdrf_angle_squared(clamp(cos_phi, 0.0, 1.0));  // phi^2, rad^2",
                "    return cdrf_fresnel_t(cos_phi) / CDRF_FRESNEL_T_NORMAL"
                " * exp(tilt * (CDRF_TILT_QUADRATIC * p2 + CDRF_TILT_QUARTIC * p2 * p2));"]


@dataclass(frozen=True)
class NoFalloff(Falloff):
    """V = 1."""
    model: ClassVar[str] = "none"
    PARAMETERS: ClassVar[tuple[str, ...]] = ()

    def evaluate(self, phi_rad, tilt=None) -> np.ndarray:
        return np.ones_like(np.asarray(phi_rad, dtype=np.float64))

    def evaluate_cos(self, cos_phi, tilt=None) -> np.ndarray:
        return np.ones_like(np.asarray(cos_phi, dtype=np.float64))

    def header_text(self) -> str:
        return ""


#: model name -> type: the one registry
MODELS: dict[str, type[Falloff]] = {c.model: c for c in (GaussianFalloff, FresnelFalloff, FresnelTiltFalloff, NoFalloff)}
#: the model names, in the order errors list them
MODEL_NAMES = tuple(MODELS)


@dataclass(frozen=True)
class PerChannelFalloff(Falloff):
    """A model fitted to R, G and B on their own: ``shared`` the channel-averaged fit (the scalar
    keys of the mapping, what older readers use), ``rgb`` the three channels' (same model)."""
    shared: Falloff = NoFalloff()
    rgb: tuple[Falloff, ...] = ()

    @property
    def model(self) -> str:                         # type: ignore[override]
        return self.shared.model

    @property
    def per_channel(self) -> bool:
        return True

    def parameters(self) -> dict:
        return self.shared.parameters()

    def to_mapping(self) -> dict:
        return {**self.shared.to_mapping(),
                "per_channel": {ch: f.parameters() for ch, f in zip(CHANNELS, self.rgb)}}

    def channels(self, n_channels: int) -> list[Falloff]:
        if n_channels != 3:
            raise ValueError(f"params['per_channel']: R, G, B falloffs for {n_channels}-channel data")
        return list(self.rgb)

    def evaluate(self, phi_rad, tilt=None) -> np.ndarray:
        """V of R, G, B: shape of ``phi_rad`` + (3,)."""
        return np.stack([f.evaluate(phi_rad, tilt) for f in self.rgb], axis=-1)

    def evaluate_cos(self, cos_phi, tilt=None) -> np.ndarray:
        return np.stack([f.evaluate_cos(cos_phi, tilt) for f in self.rgb], axis=-1)

    def describe(self) -> str:
        def numbers(f):
            return " ".join(f"{k}={v:.4g}" for k, v in f.parameters().items())
        return self.shared.describe() + "; per channel " + ", ".join(
            f"{ch} {numbers(f)}" for ch, f in zip(CHANNELS, self.rgb))

    def header_text(self) -> str:
        return "; ".join(f"{ch} {f.header_text()}" for ch, f in zip(CHANNELS, self.rgb))

    def shader_constants(self, key: str = "view_falloff", suffix: str = "") -> list[tuple[str, str, str]]:
        groups = [f.shader_constants(f"{key}.per_channel.{ch}", f"_{ch}") for ch, f in zip(CHANNELS, self.rgb)]
        return [c for same in zip(*groups) for c in same]       # R, G, B of each constant together

    def shader_body(self, names: set, vec: str) -> list[str]:   # type: ignore[override]
        return self.shared.shader_body(names, vec)

    @property
    def uses_fresnel(self) -> bool:
        return self.shared.uses_fresnel


# --------------------------------------------------------------------------- the one validation
def _number(where: str, key: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise FalloffError(where, f"key '{key}': expected a finite number, got {value!r}")
    return float(value)


def _model_from(mapping: dict, model: str, where: str, key: str) -> Falloff:
    """One model from its parameters in ``mapping`` (statistics, ``*_stderr`` and extra keys ignored)."""
    cls = MODELS[model]
    values = {}
    for name in cls.PARAMETERS:
        if name in mapping:
            values[name] = _number(where, f"{key}.{name}", mapping[name])
        elif not (cls is GaussianFalloff and name == "a"):
            raise FalloffKeyError(where, f"key '{key}.{name}': missing (required by the {model} model)")
    for name, value in mapping.items():     # a statistic may be anything; any other number must be finite
        if (name in ("model", "per_channel") or "stderr" in name or name in STATISTICS
                or name in cls.PARAMETERS):
            continue
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            _number(where, f"{key}.{name}", value)
    f = cls(**values)
    path = key.removeprefix("view_falloff").lstrip(".")
    name = f"view_falloff.{path}" if path else "view_falloff"
    if isinstance(f, GaussianFalloff) and not f.c_deg > 0:
        raise FalloffError(where, f"key 'view_falloff': {name}.c_deg must be > 0, got {f.c_deg}")
    if isinstance(f, FresnelFalloff) and not 1.0 < f.eta < 4.0:
        raise FalloffError(where, f"key 'view_falloff': {name}.eta must be in (1, 4), got {f.eta}")
    return f


def from_mapping(mapping, where: str, key: str = "view_falloff") -> Falloff:
    """The model of a ``view_falloff`` mapping, checked: :class:`FalloffError` naming ``where`` (the
    file), the key and what was expected. Statistics (``*_stderr``, ``rms_log`` ...) are dropped.

    Examples
    --------
    >>> from_mapping({"model": "fresnel", "eta": 1.41, "eta_stderr": 0.01}, "summary.json")
    FresnelFalloff(eta=1.41)
    >>> from_mapping({"model": "cosine"}, "summary.json")
    Traceback (most recent call last):
    ...
    core.falloff.FalloffError: summary.json: key 'view_falloff.model': expected one of gaussian, fresnel, fresnel-tilt, none, got 'cosine'
    """
    if isinstance(mapping, Falloff):
        return mapping
    if not isinstance(mapping, dict) or "model" not in mapping:
        raise FalloffError(where, f"key '{key}': expected an object with a 'model', got {mapping!r}")
    model = mapping["model"]
    if model not in MODELS:
        raise FalloffError(where, f"key '{key}.model': expected one of {', '.join(MODEL_NAMES)}, got {model!r}")
    shared = _model_from(mapping, model, where, key)
    if "per_channel" not in mapping:
        return shared
    per, pkey = mapping["per_channel"], f"{key}.per_channel"
    if model == "none":
        raise FalloffError(where, f"key '{pkey}': the none model has no parameters to differ per channel")
    if not isinstance(per, dict) or set(per) != set(CHANNELS):
        got = sorted(per) if isinstance(per, dict) else per
        raise FalloffError(where, f"key '{pkey}': per_channel must map R, G and B to parameter objects, "
                           f"got {got!r}")
    for ch in CHANNELS:
        if not isinstance(per[ch], dict):
            raise FalloffError(where, f"key '{pkey}.{ch}': expected an object of {model} parameters "
                               f"(per_channel must map R, G and B to parameter objects), got {per[ch]!r}")
        if per[ch].get("model", model) != model:
            raise FalloffError(where, f"key '{pkey}.{ch}.model': {per[ch]['model']!r}, but view_falloff.model is "
                               f"{model!r} (one model for all channels)")
    rgb = tuple(_model_from(per[ch], model, where, f"{pkey}.{ch}") for ch in CHANNELS)
    return PerChannelFalloff(shared=shared, rgb=rgb)


def describe_falloff(mapping) -> str:
    """:meth:`Falloff.describe` of a mapping (for summaries on screen); ``where`` in errors: ``view_falloff``.

    Examples
    --------
    >>> describe_falloff({"model": "fresnel", "eta": 1.414, "per_channel": {"R": {"eta": 1.441},
    ...                   "G": {"eta": 1.375}, "B": {"eta": 1.291}}})
    'eta=1.414; per channel R eta=1.441, G eta=1.375, B eta=1.291'
    """
    return from_mapping(mapping, "view_falloff").describe()


def fresnel_eta(view_falloff) -> float | None:
    """The refractive index a fitted view model carries (the Fresnel models; per channel, the shared fit's),
    or None. ``view_falloff``: a mapping, a :class:`Falloff` or None.

    >>> fresnel_eta({"model": "fresnel-tilt", "eta": 1.3, "b2": 0.1, "b4": 0.0}), fresnel_eta({"model": "none"})
    (1.3, None)
    """
    if not view_falloff:
        return None
    f = view_falloff if isinstance(view_falloff, Falloff) else from_mapping(view_falloff, "view_falloff")
    if isinstance(f, PerChannelFalloff):
        f = f.shared
    return float(f.eta) if isinstance(f, FresnelFalloff) else None
