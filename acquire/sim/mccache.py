"""Monte Carlo tables for any radius of any library medium: committed, cached, or made on demand (IO).

The simulated rig on Monte Carlo physics needs, per sphere radius, the table that
:func:`acquire.sim.mctable.load_radiance` reads. :class:`TableSource` finds it, in this order:

1. the committed tables (``acquire/sim/mc_tables/<medium>.npz``, or simulation.json's
   ``mc_tables_dir``), made by ``tools/make_mc_tables.py`` with 200-300k photons;
2. the cache (``SESSION/mc_tables/<medium>.npz`` for a simulated session): tables this module made
   before, used only when its header says they were made for this medium (its coefficients, eta
   and g as the library has them now), this code version (``core.mc.VERSION``, the bins) and this
   photon count; a file that is not readable or says otherwise is made again, never trusted;
3. made now with :mod:`core.mc`: ``photons`` per channel (default :data:`DEFAULT_PHOTONS`), each
   channel's seed a function of the medium's name, the radius and the channel only
   (:func:`table_seed`), so that a resumed session, or the same radius in another session, traces
   the very same photons; then written into the cache whole or not at all.

The cache lives in the session folder because the session then carries the world it was rendered
from: a copy of the session on another machine resumes with the same tables, whatever that
machine's numba would trace. Within one process a table made once is kept in memory too (keyed by
medium, radius, photons and version), so that many new sessions of the same radius (a test suite)
trace it once; :data:`COUNTS` counts what each lookup did.

Photons and time (``bench/bench_mc_ondemand.py``, wax, 2-core VM): docs/METHOD.md, "Monte Carlo
tables made on demand".
"""
from __future__ import annotations

import hashlib
import sys
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import numpy as np

from core.errors import UserError, did_you_mean
from acquire.sim.media import MEDIA, MediumSpec
from acquire.sim.mctable import (FORMAT, TabulatedRadiance, has_radius, load_radiance, radiance_from_arrays,
                                 radius_key, read_tables, run_arrays, table_path, write_tables_atomic)

#: photons per channel of a table made on demand: about 2-4 s a radius for the wax on this
#: project's 2-core VM (12-50 mm), truth row within 1.6-2.9 % RMS of the committed 300k-photon
#: tables (bench/bench_mc_ondemand.py; docs/METHOD.md)
DEFAULT_PHOTONS = 50_000
MIN_PHOTONS = 1_000
MAX_PHOTONS = 100_000_000
#: how the noisy bins become a smooth field (simulation.json ``mc_smoothing``): "theta-pooled", the fit's
#: coefficients smooth across theta and regular at the poles, the cells of a theta bin weighted alike
#: (core.mc.smooth_inner's default); "theta", the same with each cell weighted by its own standard
#: error, which reads low (1-2 % in mid-theta, 4-17 % at the poles), kept for the sessions that recorded
#: it; "bin", each theta bin on its own (cell weights), what a session simulated before the key existed
#: was rendered with
SMOOTHINGS = ("theta-pooled", "theta", "bin")
#: smoothing -> (across_theta, weights) of core.mc.smooth_inner
SMOOTHING_ARGS = {"theta-pooled": (True, "pooled"), "theta": (True, "cell"), "bin": (False, "cell")}
CACHE_FOLDER = "mc_tables"            # SESSION/mc_tables/<medium>.npz
BINS = {"n_theta": 45, "n_u": 12, "n_psi": 8}      # those of the committed tables (tools/make_mc_tables.py)
SEED_RULE = "sha256('<medium>/<radius mm>/<channel 0-2>'), first 8 bytes little-endian, through numpy's SeedSequence"

#: what lookups did, for the tests and the curious: "committed", "cached" (read from a cache file),
#: "memory" (made earlier in this process), "made" (traced now), "remade" (a cache file was refused)
COUNTS: Counter = Counter()
_MEMORY: dict[tuple, tuple[dict[str, np.ndarray], dict]] = {}


def table_seed(medium: str, radius_mm: float, channel: int) -> int:
    """The seed of one channel's run: a function of the medium's name, the radius and the channel."""
    digest = hashlib.sha256(f"{medium}/{float(radius_mm):g}/{int(channel)}".encode()).digest()
    return int(np.random.SeedSequence(int.from_bytes(digest[:8], "little")).generate_state(1)[0])


def cache_header(spec: MediumSpec, photons: int) -> dict:
    """The header a cached table of ``spec`` at ``photons`` must carry (all but ``radii_mm`` and ``runs``)."""
    from core import mc
    return {"format": FORMAT, "medium": spec.name, "source": spec.source, "eta": spec.eta, "g": spec.g,
            "sigma_s_prime_per_mm": list(spec.sigma_s_prime_per_mm), "sigma_a_per_mm": list(spec.sigma_a_per_mm),
            "bins": dict(BINS), "version": mc.VERSION, "photons": int(photons), "seed_rule": SEED_RULE,
            "made_by": "acquire.sim.mccache (on demand)",
            "units": "radiance for unit collimated irradiance E0 = 1 (as core.radiance.SphereRadiance)"}


def _mismatch(header: dict, want: dict) -> str | None:
    for key, value in want.items():
        if key in ("source", "made_by", "units", "seed_rule"):
            continue
        if header.get(key) != value:
            return f"{key} {header.get(key)!r}, expected {value!r}"
    return None


def trace_radius(spec: MediumSpec, radius_mm: float, photons: int,
                 say: Callable[[str], None] | None = None) -> tuple[dict[str, np.ndarray], dict]:
    """Trace the three channels of one sphere: (arrays in the committed tables' keys, runs for the header)."""
    from core import mc
    key = radius_key(radius_mm)
    arrays, runs = {}, {}
    for c in range(3):
        albedo, st = spec.channel(c)
        seed = table_seed(spec.name, radius_mm, c)
        t0 = time.perf_counter()
        tab = mc.simulate_sphere(albedo=albedo, g=spec.g, eta=spec.eta, optical_radius=radius_mm * st,
                                 n_photons=int(photons), seed=seed, **BINS)
        dt = time.perf_counter() - t0
        arrays.update(run_arrays(key, c, tab))
        e = tab.energy
        strong = tab.phi0 >= 0.05 * tab.phi0.max()
        se = float(np.max(tab.phi0_se[strong] / tab.phi0[strong]))
        runs[f"{key}_c{c}"] = {"photons": int(photons), "seed": seed, "seconds": round(dt, 2),
                               "truth_rel_se_max": se, "balance": e.balance}
        if say is not None:
            say(f"  {spec.name} r={radius_mm:g} mm {'RGB'[c]}: {photons} photons, {dt:.1f} s, truth row rel. SE "
                f"<= {100 * se:.1f} %")
    return arrays, runs


def _stderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


class TableSource:
    """Where a medium's per-radius Monte Carlo models come from (module docstring).

    Parameters
    ----------
    medium : str
        A name of :data:`acquire.sim.media.MEDIA`.
    tables_dir : path, optional
        The committed tables' folder (default ``acquire/sim/mc_tables``).
    cache_dir : path, optional
        Where tables made on demand are kept (a session's ``mc_tables``); None: in memory only.
    photons : int
        Photons per channel of a table made on demand; 0: never make one (a radius missing from the
        committed tables is then the one-line error naming tools/make_mc_tables.py, as before).
    say : callable
        Where the lines about making a table go (default stderr).
    """

    def __init__(self, medium: str, *, tables_dir: str | Path | None = None, cache_dir: str | Path | None = None,
                 photons: int = DEFAULT_PHOTONS, say: Callable[[str], None] | None = None,
                 where: str = "simulation.json", smoothing: str = "theta-pooled"):
        if medium not in MEDIA:
            raise UserError(where, f"mc_medium {medium!r} is not in acquire.sim.media",
                            hint=did_you_mean(medium, MEDIA) or f"one of {', '.join(sorted(MEDIA))}")
        if isinstance(photons, bool) or not isinstance(photons, int) or not (
                photons == 0 or MIN_PHOTONS <= photons <= MAX_PHOTONS):
            raise UserError(where, f"mc_photons: expected 0 (never make a table) or an integer "
                            f"{MIN_PHOTONS}..{MAX_PHOTONS}, got {photons!r}")
        if smoothing not in SMOOTHINGS:
            raise UserError(where, f"mc_smoothing: expected one of {', '.join(SMOOTHINGS)}, got {smoothing!r}")
        self.spec = MEDIA[medium]
        self.across_theta, self.weights = SMOOTHING_ARGS[smoothing]
        self.tables_dir = tables_dir
        self.cache_dir = None if cache_dir is None else Path(cache_dir)
        self.photons = int(photons)
        self.say = say if say is not None else _stderr
        self._committed: tuple[dict, dict] | None = None
        self._cached: dict[str, np.ndarray] | None = None

    @property
    def cache_path(self) -> Path | None:
        return None if self.cache_dir is None else table_path(self.spec.name, self.cache_dir)

    def _committed_tables(self) -> tuple[dict, dict]:
        if self._committed is None:
            path = table_path(self.spec.name, self.tables_dir)
            self._committed = read_tables(path) if path.exists() or self.photons == 0 else ({}, {})
        return self._committed

    def _cache_arrays(self) -> dict[str, np.ndarray]:
        """The cache file's arrays when its header matches; {} (and a line saying why) otherwise."""
        if self._cached is not None:
            return self._cached
        self._cached = {}
        path = self.cache_path
        if path is None or not path.exists():
            return self._cached
        try:
            header, arrays = read_tables(path)
        except UserError as exc:
            COUNTS["remade"] += 1
            self.say(f"{path}: not a readable table ({str(exc).splitlines()[0]}); it is made again")
            return self._cached
        why = _mismatch(header, cache_header(self.spec, self.photons))
        if why is not None:
            COUNTS["remade"] += 1
            self.say(f"{path}: made by other settings ({why}); it is made again")
            return self._cached
        self._cached = arrays
        return self._cached

    def radiance(self, radius_mm: float) -> TabulatedRadiance:
        """The model of a sphere of ``radius_mm`` (committed, cached, or traced now and cached)."""
        header, arrays = self._committed_tables()
        if has_radius(arrays, radius_mm):
            COUNTS["committed"] += 1
            return radiance_from_arrays(arrays, radius_mm, float(header["eta"]), across_theta=self.across_theta,
                                        weights=self.weights)
        if self.photons == 0:                    # never make one: the committed tables' own error
            return load_radiance(self.spec.name, radius_mm, self.tables_dir, across_theta=self.across_theta,
                                 weights=self.weights)
        cached = self._cache_arrays()
        if has_radius(cached, radius_mm):
            COUNTS["cached"] += 1
            return radiance_from_arrays(cached, radius_mm, self.spec.eta, across_theta=self.across_theta,
                                        weights=self.weights)
        return radiance_from_arrays(self._make(radius_mm), radius_mm, self.spec.eta, across_theta=self.across_theta,
                                    weights=self.weights)

    def _make(self, radius_mm: float) -> dict[str, np.ndarray]:
        from core import mc
        memo_key = (self.spec, radius_key(radius_mm), self.photons, mc.VERSION, tuple(BINS.items()))
        if memo_key in _MEMORY:
            new, runs = _MEMORY[memo_key]
            COUNTS["memory"] += 1
        else:
            where = table_path(self.spec.name, self.tables_dir)
            self.say(f"Monte Carlo: no {radius_mm:g} mm sphere of {self.spec.name} in {where}; tracing it now "
                     f"(3 x {self.photons} photons, seeds from medium and radius)")
            thinnest = min(radius_mm * self.spec.channel(c)[1] for c in range(3))
            if thinnest < 5.0:
                self.say(f"Monte Carlo: a {radius_mm:g} mm sphere of {self.spec.name} is {thinnest:.1f} mean free paths "
                         "across (radius); below 5 the truth row's estimator is noisy (core/mc.py)")
            t0 = time.perf_counter()
            new, runs = trace_radius(self.spec, radius_mm, self.photons, self.say)
            COUNTS["made"] += 1
            _MEMORY[memo_key] = (new, runs)
            self.say(f"Monte Carlo: {self.spec.name} r={radius_mm:g} mm made in {time.perf_counter() - t0:.1f} s"
                     + (f"; kept in {self.cache_path}" if self.cache_path else ""))
        if self.cache_path is not None:
            self._write_cache(radius_mm, new, runs)
        return new

    def _write_cache(self, radius_mm: float, new: dict[str, np.ndarray], runs: dict) -> None:
        arrays = {**self._cache_arrays(), **new}
        old_runs = {}
        if self.cache_path.exists() and self._cached:
            try:
                old_runs = dict(read_tables(self.cache_path)[0].get("runs", {}))
            except UserError:
                old_runs = {}
        radii = sorted({float(k[1:].split("_")[0]) for k in arrays if k.startswith("r") and k.endswith("_c0_inner")})
        header = {**cache_header(self.spec, self.photons), "radii_mm": radii, "runs": {**old_runs, **runs}}
        for stale in self.cache_path.parent.glob(f"{self.cache_path.name}*.tmp"):
            stale.unlink(missing_ok=True)        # a write killed half way (acquire run holds the session lock)
        try:
            write_tables_atomic(self.cache_path, header, arrays)
        except OSError as exc:
            raise UserError(str(self.cache_path), f"cannot write: {exc.strerror or exc}",
                            "free some disk space (or make the session folder writable), then run again") from None
        self._cached = arrays


def clear_memory() -> None:
    """Forget the tables made in this process (the tests use it to see the cache file read)."""
    _MEMORY.clear()
