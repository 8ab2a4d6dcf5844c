"""Monte Carlo radiance tables on disk, and the simulator's radiance model that interpolates them (IO + core).

One compressed ``.npz`` per medium (``acquire/sim/mc_tables/<medium>.npz`` by default, written by
``tools/make_mc_tables.py``) holds, per sphere radius and channel (R, G, B), the arrays of
:class:`core.mc.SphereTable` that rendering needs: ``inner`` (L / T(phi), float32) and
its standard error (float16), the truth row ``phi0`` and its standard error, and the energy
balance; and per channel the semi-infinite slab's diffuse reflectance and its radiance at a few
incidence angles. A JSON header (``header``) says what made them: medium, photons, seed, bins,
code version.
"""
from __future__ import annotations

import io
import json
import os
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.errors import UserError
from core.falloff import FresnelFalloff
from core.fresnel import fresnel_transmittance

TABLE_DIR = Path(__file__).parent / "mc_tables"
FORMAT = "cdrf-mc-tables/1"
SCRIPT = "tools/make_mc_tables.py"


def radius_key(radius_mm: float) -> str:
    return f"r{float(radius_mm):g}"


def table_path(medium: str, folder: str | Path | None = None) -> Path:
    return Path(folder if folder is not None else TABLE_DIR) / f"{medium}.npz"


def write_tables_atomic(path: str | Path, header: dict, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` and the JSON ``header`` as one compressed npz, whole or not at all."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    np.savez_compressed(buf, header=np.array(json.dumps(header, sort_keys=True)), **arrays)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(buf.getvalue())
        os.chmod(tmp, 0o644)                   # mkstemp makes it private; a table is for everyone
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def read_tables(path: str | Path) -> tuple[dict, dict[str, np.ndarray]]:
    """(header, arrays) of a table file; UserError when it is missing or not one."""
    path = Path(path)
    if not path.exists():
        raise UserError(str(path), "no Monte Carlo table file for this medium",
                        hint=f"run: python {SCRIPT} --medium {path.stem}")
    try:
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:       # closed on a damaged file too
            header = json.loads(str(z["header"]))
            arrays = {k: z[k] for k in z.files if k != "header"}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:    # a damaged or truncated file
        raise UserError(str(path), f"not a Monte Carlo table file ({exc})",
                        hint=f"run again: python {SCRIPT} --medium {path.stem}") from None
    if header.get("format") != FORMAT:
        raise UserError(str(path), f"format {header.get('format')!r}, expected {FORMAT!r}",
                        hint=f"run again: python {SCRIPT} --medium {path.stem}")
    return header, arrays


@dataclass(frozen=True)
class TabulatedRadiance:
    """The sphere's radiance from a Monte Carlo table: the interface of ``SphereRadiance``.

    ``inner``: (3, n_theta, n_u, n_psi) L / T(phi) per channel on bin centres (theta uniform on
    [0, pi], u = sin^2 phi uniform on [0, 1], psi uniform on [0, pi]); ``phi0`` (3, n_theta) the
    truth row. Interpolation is trilinear on bin centres; theta and psi are even about their end
    points (clamped there), u is extrapolated linearly beyond the first and last centres (the same
    line the binned phi = 0 estimate uses); L = T(phi) x interpolated L / T, clipped at zero.
    With ``coef`` (the smoothed table), L / T is the fitted form itself in u and psi (linear between
    theta centres), so along the normal it is exactly the truth row.
    """
    inner: np.ndarray
    phi0: np.ndarray
    eta: float
    radius_mm: float = 0.0
    coef: np.ndarray | None = None      # (3, n_theta, K): the smooth form of mc.smooth_inner, used when given

    def view_factor(self, phi_rad) -> np.ndarray:
        """The exit transmittance T(phi) / T(0) (what the tabulated L / T is multiplied by)."""
        return FresnelFalloff(eta=self.eta).evaluate(phi_rad)

    def profile_phi0(self, theta_rad) -> np.ndarray:
        """Truth L(theta, phi = 0) per channel (..., 3), linear between bin centres, flat beyond the end ones."""
        t = np.asarray(theta_rad, dtype=np.float64)
        n = self.phi0.shape[1]
        centres = (np.arange(n) + 0.5) * np.pi / n
        return np.stack([np.interp(t, centres, self.phi0[c]) for c in range(3)], axis=-1)

    def radiance_vectors(self, n, l, v) -> np.ndarray:
        """Radiance (..., 3) for unit normals n, light direction l and view directions v (towards the camera)."""
        n = np.asarray(n, dtype=np.float64)
        l = np.broadcast_to(np.asarray(l, dtype=np.float64), n.shape)
        v = np.asarray(v, dtype=np.float64)
        cl = np.clip(np.sum(n * l, axis=-1), -1.0, 1.0)
        cv = np.clip(np.sum(n * v, axis=-1), 0.0, 1.0)
        lt = l - cl[..., None] * n
        vt = v - cv[..., None] * n
        den = np.sqrt(np.sum(lt * lt, axis=-1) * np.sum(vt * vt, axis=-1))
        cpsi = np.where(den > 1e-12, np.sum(lt * vt, axis=-1) / np.maximum(den, 1e-300), 1.0)
        nt, nu, npsi = self.inner.shape[1:]
        ft = np.clip(np.arccos(cl) / np.pi * nt - 0.5, 0.0, nt - 1.0)
        if self.coef is not None:
            from core.mc import smooth_basis
            t0 = fresnel_transmittance(1.0, self.eta)
            it = np.minimum(ft.astype(np.intp), nt - 2).ravel()
            wt = ft.ravel() - it
            basis = smooth_basis(1.0 - cv.ravel() ** 2, np.arccos(np.clip(cpsi, -1.0, 1.0)).ravel())
            out = np.empty((it.size, 3))
            for c in range(3):
                k = self.coef[c]
                val = (1.0 - wt) * (self.phi0[c, it] / t0 + np.sum(k[it] * basis, axis=1)) \
                    + wt * (self.phi0[c, it + 1] / t0 + np.sum(k[it + 1] * basis, axis=1))
                out[:, c] = val
            out = out.reshape(n.shape[:-1] + (3,))
            return np.maximum(out, 0.0) * fresnel_transmittance(cv, self.eta)[..., None]
        fu = (1.0 - cv * cv) * nu - 0.5
        fp = np.clip(np.arccos(np.clip(cpsi, -1.0, 1.0)) / np.pi * npsi - 0.5, 0.0, npsi - 1.0)
        it = np.minimum(ft.astype(np.intp), nt - 2)
        iu = np.clip(np.floor(fu).astype(np.intp), 0, nu - 2)
        ip = np.minimum(fp.astype(np.intp), npsi - 2)
        wt, wu, wp = ft - it, fu - iu, fp - ip          # wu may leave [0, 1]: linear extrapolation in u
        out = np.zeros(n.shape[:-1] + (3,))
        for c in range(3):
            tab = self.inner[c]
            acc = 0.0
            for dt, at in ((0, 1.0 - wt), (1, wt)):
                for du, au in ((0, 1.0 - wu), (1, wu)):
                    for dp, ap in ((0, 1.0 - wp), (1, wp)):
                        acc = acc + at * au * ap * tab[it + dt, iu + du, ip + dp]
            out[..., c] = acc
        return np.maximum(out, 0.0) * fresnel_transmittance(cv, self.eta)[..., None]


def load_radiance(medium: str, radius_mm: float, folder: str | Path | None = None, *,
                  smooth: bool = True, across_theta: bool = True, weights: str = "pooled") -> TabulatedRadiance:
    """The tabulated model of one sphere; a one-line UserError naming the script when it is missing.

    ``smooth`` (default): the bins' L / T replaced by :func:`core.mc.smooth_inner`'s fit,
    pinned to the truth row at phi = 0 (a few hundred thousand photons leave ~11 % noise per cell;
    the fit about a third of that, and a camera along the normal then sees the truth row exactly).
    ``across_theta`` (default): the fit's coefficients smooth across theta and regular at the poles
    (against a 3M-photon run of the same sphere, 30-70 % less error than bin by bin); False: bin by
    bin, as sessions simulated before ``mc_smoothing`` existed were rendered. ``weights``: of the cells
    within a theta bin (core.mc.smooth_inner's: "pooled", or "cell" as the tables were first smoothed).
    ``smooth=False``: the raw bins.
    """
    path = table_path(medium, folder)
    header, arrays = read_tables(path)
    if not has_radius(arrays, radius_mm):
        have = ", ".join(f"{r:g}" for r in sorted(header.get("radii_mm", [])))
        raise UserError(str(path), f"no Monte Carlo table for a {radius_mm:g} mm sphere (have {have} mm)",
                        hint=f"run: python {SCRIPT} --medium {medium} --radii {radius_mm:g}")
    return radiance_from_arrays(arrays, radius_mm, float(header["eta"]), smooth=smooth, across_theta=across_theta,
                                weights=weights)


def run_arrays(key: str, channel: int, tab) -> dict[str, np.ndarray]:
    """The arrays a table file keeps of one sphere run (a :class:`core.mc.SphereTable`), under ``key``'s names."""
    e = tab.energy
    k = f"{key}_c{channel}"
    return {f"{k}_inner": tab.inner.astype(np.float32), f"{k}_inner_se": tab.inner_se.astype(np.float16),
            f"{k}_phi0": tab.phi0, f"{k}_phi0_se": tab.phi0_se,
            f"{k}_energy": np.array([e.specular, e.entered, e.leaving, e.absorbed, e.roulette_killed,
                                     e.roulette_added])}


@dataclass(frozen=True)
class TruthRow:
    """A table's phi = 0 truth row of one sphere, shaped as the material fit's profile rows."""
    kappa_per_mm: float
    theta_deg: np.ndarray
    values: np.ndarray        # (n_theta, 3)
    stderr: np.ndarray
    measured: np.ndarray
    model_stderr: None = None


def truth_rows(medium: str, radii, folder: str | Path | None = None) -> tuple[dict, list[TruthRow]]:
    """(header, rows): the table's phi = 0 rows at ``radii`` (R, G, B), every bin measured."""
    header, arrays = read_tables(table_path(medium, folder))
    n = header["bins"]["n_theta"]
    theta = (np.arange(n) + 0.5) * 180.0 / n
    rows = []
    for r in radii:
        k = radius_key(r)
        v = np.stack([arrays[f"{k}_c{c}_phi0"] for c in range(3)], axis=1).astype(np.float64)
        se = np.stack([arrays[f"{k}_c{c}_phi0_se"] for c in range(3)], axis=1).astype(np.float64)
        rows.append(TruthRow(1.0 / float(r), theta, v, se, np.ones(n, bool)))
    return header, rows


def has_radius(arrays: dict[str, np.ndarray], radius_mm: float) -> bool:
    """Whether a table file's arrays hold every channel of the sphere of ``radius_mm``."""
    key = radius_key(radius_mm)
    return all(f"{key}_c{c}_{part}" in arrays for c in range(3) for part in ("inner", "inner_se", "phi0"))


def radiance_from_arrays(arrays: dict[str, np.ndarray], radius_mm: float, eta: float, *,
                         smooth: bool = True, across_theta: bool = True, weights: str = "pooled") -> TabulatedRadiance:
    """The :class:`TabulatedRadiance` of one radius of a table file's arrays (see :func:`load_radiance`)."""
    key = radius_key(radius_mm)
    phi0 = np.stack([arrays[f"{key}_c{c}_phi0"].astype(np.float64) for c in range(3)])
    inner = np.stack([arrays[f"{key}_c{c}_inner"].astype(np.float64) for c in range(3)])
    coef = None
    if smooth:
        from core.mc import smooth_inner
        fits = [smooth_inner(arrays[f"{key}_c{c}_inner"], arrays[f"{key}_c{c}_inner_se"], phi0[c], eta,
                             across_theta=across_theta, weights=weights) for c in range(3)]
        inner = np.stack([f[0] for f in fits])
        coef = np.stack([f[2] for f in fits])
    return TabulatedRadiance(inner=inner, phi0=phi0, eta=eta, radius_mm=float(radius_mm), coef=coef)
