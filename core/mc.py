"""Monte Carlo light transport in a homogeneous medium inside a smooth dielectric sphere or slab (core).

An independent reference for the simulated rig: no diffusion approximation, no locally flat
surface, every scattering order. One scalar medium (one colour channel) per run:

- a collimated beam of unit irradiance E0 = 1 (per unit beam cross-section) arrives along -z;
- at entry the unpolarised Fresnel reflectance is split off (its weight is the specular term,
  not tallied: the camera's crossed polarizers remove it) and the rest is refracted (Snell);
- inside, free paths are exponential in sigma_t = sigma_s + sigma_a; each collision scatters with
  the Henyey-Greenstein phase function (anisotropy g) and keeps the weight albedo * w (implicit
  capture; the absorbed (1 - albedo) w is tallied); below ``W_MIN`` a weight plays Russian
  roulette (survives with probability ``ROULETTE_P``, weight / ROULETTE_P), so the estimate stays
  unbiased and the killed and added weights are both tallied;
- at every boundary hit the weight splits: (1 - R) w leaves along the refracted direction and is
  tallied, R w is reflected and goes on (R = 1 beyond the critical angle: total internal
  reflection).

Per run, entering = leaving + absorbed + killed - added holds exactly (floating point), and
killed - added is zero in expectation (:class:`Energy`).

Optical scaling: with lengths in mean free paths (1/sigma_t) the result depends only on
(albedo, g, eta, R sigma_t); radiance for E0 = 1 is dimensionless, so it is the same number for
any sigma_t with the same optical radius.

Sphere tally (:func:`simulate_sphere`): the outgoing radiance L(theta, phi, psi) for unit incident
irradiance, in the units of :class:`core.radiance.SphereRadiance` (E0 = 1):

- theta: angle between the exit point's outward normal and the direction to the light, 0..pi,
  uniform bins;
- phi: angle between the exit direction and the normal, bins uniform in u = sin^2(phi) (equal
  projected solid angle);
- psi: angle of the exit direction's tangential part from the tangential direction towards the
  light, 0..pi (the mirror image psi -> -psi is folded in by symmetry);
- L_bin = exiting power / (area x projected solid angle) of the bin, power in units of E0 times the
  beam cross-section pi R^2. Two tables are kept: L itself, and L / T(phi) (the radiance just
  inside the surface, the weight before the exit transmittance; smooth up to grazing, so it is
  the one to interpolate: L = T(phi) interp(L / T)).

Standard errors come from ``n_batches`` independent batches (the spread of the batch means), so
the correlation of one photon's many exits (weight splitting) is accounted for.

The truth row L(theta, phi = 0) (``SphereTable.phi0``): a next-event estimate. The ray leaving
the sphere along the normal at x runs inside along the diameter through x, so every collision at p
(weight w after absorption, arriving along d) sends radiance towards the two surface points on
the line through the centre and p: w p_HG(d . (+-p/|p|)) exp(-(R -+ |p|)), and, because
dA ds = (R / |p|)^2 dV along such lines, the bin's area-averaged radiance just inside is the sum
of w p_HG exp(-s) (R / |p|)^2 over collisions divided by the bin's area; outside it is T(0) / eta^2
of that (radiance theorem), with the ray's normal-incidence reflection at the antipode
(R0 exp(-2R)) summed as a geometric series. Every collision contributes, so the row has far less
noise than any phi bin; it leaves out only the unscattered beam (a caustic at theta = pi, weight
exp(-2 R sigma_t)). The estimator's variance grows as 1/|p|^2 at the centre, damped by
exp(-R sigma_t): use optical radii >= 5. A second, independent estimate from the bins
(:func:`phi0_row_binned`, a line in u through the first two u bins, bias <= (2/3) |c| du^2 for a
row a + b u + c u^2) checks it in the tests.

Speed (numba, one thread; compiled on first call, ~6 s, then cached on disk where the source
folder or numba's user cache is writable; ``CDRF_MC_NOCACHE=1`` turns the cache off): for the
wax's green channel (albedo 0.992, g 0.5) 16-18 thousand photons per second on a 15 mm sphere,
7-7.5 thousand on a 50 mm sphere and a semi-infinite slab, measured on a shared 2-core VM at a
load average of 11 (an idle core is about 2-3 x faster). Photons per second fall with the number
of collisions per photon (about sigma_s / sigma_a at most; g 0.8 costs 2.5 x the wax's g 0.5).
``bench/bench_mc.py`` prints photons, standard error and seconds side by side.
"""
from __future__ import annotations

import hashlib
import math
import os
from dataclasses import dataclass

import numba
import numpy as np

W_MIN = 1e-3            # Russian roulette below this weight
ROULETTE_P = 0.1        # survival probability
VERSION = "mc/1"        # written into tables; change when the transport or the tally changes


def _jit(fn):
    """numba's njit with its on-disk cache where a cache location is writable, else without one."""
    if os.environ.get("CDRF_MC_NOCACHE"):
        return numba.njit(cache=False, fastmath=False)(fn)
    try:
        return numba.njit(cache=True, fastmath=False)(fn)
    except RuntimeError:                       # no writable locator (read-only checkout, no home)
        return numba.njit(cache=False, fastmath=False)(fn)





@_jit
def _hg_cos(g, xi):
    if abs(g) < 1e-6:
        return 2.0 * xi - 1.0
    t = (1.0 - g * g) / (1.0 - g + 2.0 * g * xi)
    c = (1.0 + g * g - t * t) / (2.0 * g)
    return min(1.0, max(-1.0, c))

@_jit
def _scatter_dir(ux, uy, uz, ct, ph):
    st = math.sqrt(max(0.0, 1.0 - ct * ct))
    cp, sp = math.cos(ph), math.sin(ph)
    if abs(uz) > 0.99999:
        s = 1.0 if uz > 0 else -1.0
        return st * cp, st * sp, s * ct
    d = math.sqrt(1.0 - uz * uz)
    nx = st * (ux * uz * cp - uy * sp) / d + ux * ct
    ny = st * (uy * uz * cp + ux * sp) / d + uy * ct
    nz = -st * cp * d + uz * ct
    n = math.sqrt(nx * nx + ny * ny + nz * nz)
    return nx / n, ny / n, nz / n

@_jit
def _fresnel_out(cos_i, eta):
    """Reflectance for light inside (index eta) hitting the boundary at cos_i (> 0); cos of the exit angle."""
    st2 = eta * eta * (1.0 - cos_i * cos_i)
    if st2 >= 1.0:
        return 1.0, 0.0
    ct = math.sqrt(1.0 - st2)
    rs = (eta * cos_i - ct) / (eta * cos_i + ct)
    rp = (eta * ct - cos_i) / (eta * ct + cos_i)
    return 0.5 * (rs * rs + rp * rp), ct

@_jit
def _fresnel_in(cos_i, eta):
    """Reflectance for light from air at cos_i onto the medium; cos of the refracted angle."""
    st2 = (1.0 - cos_i * cos_i) / (eta * eta)
    ct = math.sqrt(1.0 - st2)
    rs = (cos_i - eta * ct) / (cos_i + eta * ct)
    rp = (eta * cos_i - ct) / (eta * cos_i + ct)
    return 0.5 * (rs * rs + rp * rp), ct


@_jit
def _hg_pdf(g, c):
    """Henyey-Greenstein phase function (1/sr) at cos(scattering angle) c."""
    d = 1.0 + g * g - 2.0 * g * c
    return (1.0 - g * g) / (4.0 * math.pi * d * math.sqrt(d))


@_jit
def _roulette(w, alive, capped, energy):
    """Russian roulette below ``W_MIN`` (unbiased: the killed and the added weight are both tallied,
    ``energy[4]`` and ``energy[5]``) and the collision cap (``energy[4]`` and ``energy[8]``, a cap that
    never binds in practice); returns the new weight and whether the photon goes on."""
    if w < W_MIN:
        if np.random.random() < ROULETTE_P:
            energy[5] += w * (1.0 / ROULETTE_P - 1.0)
            w /= ROULETTE_P
        else:
            energy[4] += w
            alive = False
    if capped and alive:
        energy[4] += w
        energy[8] += w
        alive = False
    return w, alive


@_jit
def _sphere(n_photons, seed, albedo, g, eta, radius, n_theta, n_u, n_psi, n_batches, max_collisions,
           tab_l, tab_i, tab_l1, tab_n, energy):
    np.random.seed(seed)
    r2 = radius * radius
    pi = math.pi
    for k in range(n_photons):
        b = k * n_batches // n_photons
        # entry: uniform on the beam's disk, beam along -z
        rr = radius * math.sqrt(np.random.random())
        a = 2.0 * pi * np.random.random()
        px, py = rr * math.cos(a), rr * math.sin(a)
        pz = math.sqrt(max(r2 - px * px - py * py, 0.0))
        nz = pz / radius                              # cos of incidence (light along +z)
        if nz <= 0.0:
            energy[b, 1] += 1.0
            continue
        rf, ct = _fresnel_in(nz, eta)
        w = 1.0 - rf
        energy[b, 0] += w
        energy[b, 1] += rf
        # refracted direction: d = -z / eta + (cos_i / eta - cos_t) n, n = p / R
        dx = (nz / eta - ct) * px / radius
        dy = (nz / eta - ct) * py / radius
        dz = -1.0 / eta + (nz / eta - ct) * nz
        dn = math.sqrt(dx * dx + dy * dy + dz * dz)
        dx, dy, dz = dx / dn, dy / dn, dz / dn
        order = 0
        alive = True
        n_coll = 0
        while alive:
            s = -math.log(1.0 - np.random.random())
            bb = px * dx + py * dy + pz * dz
            c = px * px + py * py + pz * pz - r2
            disc = math.sqrt(max(bb * bb - c, 0.0))
            if bb <= 0.0:
                tb = -bb + disc
            else:
                tb = -c / (bb + disc) if c < 0.0 else 0.0
            if s < tb:
                px += s * dx
                py += s * dy
                pz += s * dz
                energy[b, 3] += w * (1.0 - albedo)
                w *= albedo
                order += 1
                n_coll += 1
                # next-event estimate of the radiance leaving along the normal: the radial line
                # through p meets the surface at R p/|p| (distance R - r) and at -R p/|p| (R + r)
                rp = math.sqrt(px * px + py * py + pz * pz)
                if rp > 1e-12:
                    cr = (dx * px + dy * py + dz * pz) / rp
                    jac = (radius / rp) * (radius / rp)
                    it1 = min(int(math.acos(max(-1.0, min(1.0, pz / rp))) / pi * n_theta), n_theta - 1)
                    tab_n[b, it1] += w * _hg_pdf(g, cr) * math.exp(-(radius - rp)) * jac
                    tab_n[b, n_theta - 1 - it1] += w * _hg_pdf(g, -cr) * math.exp(-(radius + rp)) * jac
                ctg = _hg_cos(g, np.random.random())
                dx, dy, dz = _scatter_dir(dx, dy, dz, ctg, 2.0 * pi * np.random.random())
                w, alive = _roulette(w, alive, n_coll >= max_collisions, energy[b])
                continue
            # boundary
            px += tb * dx
            py += tb * dy
            pz += tb * dz
            pn = math.sqrt(px * px + py * py + pz * pz)
            px, py, pz = px * radius / pn, py * radius / pn, pz * radius / pn
            nx, ny, nz = px / radius, py / radius, pz / radius
            ci = dx * nx + dy * ny + dz * nz
            if ci <= 0.0:
                ci = 1e-12
            rf, cto = _fresnel_out(ci, eta)
            if rf < 1.0:
                we = w * (1.0 - rf)
                # exit direction o = eta d + (cos_t - eta cos_i) n
                ox = eta * dx + (cto - eta * ci) * nx
                oy = eta * dy + (cto - eta * ci) * ny
                oz = eta * dz + (cto - eta * ci) * nz
                it = min(int(math.acos(max(-1.0, min(1.0, nz))) / pi * n_theta), n_theta - 1)
                u = 1.0 - cto * cto
                iu = min(int(u * n_u), n_u - 1)
                lt = math.sqrt(max(1.0 - nz * nz, 0.0))
                ot = math.sqrt(max(u, 0.0))
                if lt > 1e-9 and ot > 1e-9:
                    cpsi = (oz - cto * nz) / (lt * ot)
                else:
                    # at the pole or along the normal the azimuth is undefined: any psi (the x axis)
                    cpsi = (ox - cto * nx) / ot if ot > 1e-9 else 1.0
                psi = math.acos(max(-1.0, min(1.0, cpsi)))
                ip = min(int(psi / pi * n_psi), n_psi - 1)
                tab_l[b, it, iu, ip] += we
                tab_i[b, it, iu, ip] += w
                if order == 1:
                    tab_l1[b, it, iu, ip] += we
                    energy[b, 6] += we
                elif order == 0:
                    energy[b, 7] += we
                energy[b, 2] += we
                w *= rf
            # reflect
            dx -= 2.0 * ci * nx
            dy -= 2.0 * ci * ny
            dz -= 2.0 * ci * nz
            if w < W_MIN:
                if np.random.random() < ROULETTE_P:
                    energy[b, 5] += w * (1.0 / ROULETTE_P - 1.0)
                    w /= ROULETTE_P
                else:
                    energy[b, 4] += w
                    alive = False

@_jit
def _slab(n_photons, seed, albedo, g, eta, thickness, cos_inc, n_u, n_psi, n_batches, max_collisions,
         tab_r, tab_r1, energy):
    """Depth z in [0, thickness] (inf: semi-infinite); the light's tangential direction is +x."""
    np.random.seed(seed)
    pi = math.pi
    rf0, ct0 = _fresnel_in(cos_inc, eta)
    st0 = math.sqrt(max(1.0 - ct0 * ct0, 0.0))
    for k in range(n_photons):
        b = k * n_batches // n_photons
        w = 1.0 - rf0
        energy[b, 0] += w
        energy[b, 1] += rf0
        x, y, z = 0.0, 0.0, 0.0
        dx, dy, dz = -st0, 0.0, ct0
        order = 0
        alive = True
        n_coll = 0
        while alive:
            s = -math.log(1.0 - np.random.random())
            if dz > 0.0:
                tb = (thickness - z) / dz
            elif dz < 0.0:
                tb = -z / dz
            else:
                tb = math.inf
            if s < tb:
                x += s * dx
                y += s * dy
                z += s * dz
                energy[b, 3] += w * (1.0 - albedo)
                w *= albedo
                order += 1
                n_coll += 1
                ctg = _hg_cos(g, np.random.random())
                dx, dy, dz = _scatter_dir(dx, dy, dz, ctg, 2.0 * pi * np.random.random())
                w, alive = _roulette(w, alive, n_coll >= max_collisions, energy[b])
                continue
            top = dz < 0.0
            z = 0.0 if top else thickness
            ci = abs(dz)
            rf, cto = _fresnel_out(ci, eta)
            if rf < 1.0:
                we = w * (1.0 - rf)
                if top:
                    energy[b, 2] += we
                    if order == 0:
                        energy[b, 7] += we
                    else:
                        u = 1.0 - cto * cto
                        iu = min(int(u * n_u), n_u - 1)
                        ot = math.sqrt(max(u, 0.0))
                        cpsi = eta * dx / ot if ot > 1e-9 else 1.0
                        psi = math.acos(max(-1.0, min(1.0, cpsi)))
                        ip = min(int(psi / pi * n_psi), n_psi - 1)
                        tab_r[b, iu, ip] += we
                        if order == 1:
                            tab_r1[b, iu, ip] += we
                else:
                    energy[b, 2] += we
                    energy[b, 9] += we
                    if order == 0:
                        energy[b, 10] += we
                w *= rf
            dz = -dz
            if w < W_MIN:
                if np.random.random() < ROULETTE_P:
                    energy[b, 5] += w * (1.0 / ROULETTE_P - 1.0)
                    w /= ROULETTE_P
                else:
                    energy[b, 4] += w
                    alive = False



# energy columns
_E_ENTER, _E_SPEC, _E_LEAVE, _E_ABS, _E_KILL, _E_ADD, _E_SINGLE, _E_UNSC, _E_CAP, _E_TRANS, _E_TRANS_UNSC = range(11)
_N_E = 11
MAX_COLLISIONS = 10_000_000


@dataclass(frozen=True)
class Energy:
    """Where the incident power went, per unit incident power (sums over all photons / n_photons).

    ``entered = leaving + absorbed + killed - added`` exactly per run; ``killed - added`` (Russian
    roulette) is zero in expectation. For the slab, ``leaving`` counts both faces and
    ``transmitted`` the bottom face's share.
    """
    specular: float
    entered: float
    leaving: float
    absorbed: float
    roulette_killed: float
    roulette_added: float
    single: float
    unscattered: float
    transmitted: float = 0.0
    transmitted_unscattered: float = 0.0

    @property
    def balance(self) -> float:
        """entered - (leaving + absorbed + killed - added): zero up to rounding."""
        return self.entered - (self.leaving + self.absorbed + self.roulette_killed - self.roulette_added)


def _energy(e: np.ndarray, n: int) -> Energy:
    t = e.sum(axis=0) / n
    return Energy(specular=t[_E_SPEC], entered=t[_E_ENTER], leaving=t[_E_LEAVE], absorbed=t[_E_ABS],
                  roulette_killed=t[_E_KILL], roulette_added=t[_E_ADD], single=t[_E_SINGLE],
                  unscattered=t[_E_UNSC], transmitted=t[_E_TRANS], transmitted_unscattered=t[_E_TRANS_UNSC])


def _check_medium(albedo, g, eta):
    if not 0.0 <= albedo <= 1.0:
        raise ValueError(f"albedo: expected 0..1, got {albedo}")
    if not 0.0 <= g <= 0.95:
        raise ValueError(f"g: expected 0..0.95, got {g}")
    if not 1.0 <= eta <= 3.0:
        raise ValueError(f"eta: expected 1..3, got {eta}")


def _mean_se(batches: np.ndarray, n_photons: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean per photon and its standard error from the batch sums (axis 0); batches are near-equal in size."""
    nb = batches.shape[0]
    sizes = np.array([(np.arange(n_photons) * nb // n_photons == i).sum() for i in range(nb)], dtype=np.float64)
    shape = (nb,) + (1,) * (batches.ndim - 1)
    per = batches / sizes.reshape(shape)
    mean = batches.sum(axis=0) / n_photons
    se = per.std(axis=0, ddof=1) / np.sqrt(nb)
    return mean, se


@dataclass(frozen=True)
class SphereTable:
    """The sphere's outgoing radiance for E0 = 1, one scalar medium (one channel).

    Arrays are (n_theta, n_u, n_psi); ``*_se`` their standard errors. ``radiance`` is L,
    ``inner`` is L / T(phi) (see the module docstring), ``single`` the once-scattered part of L.
    ``phi0`` (n_theta,) is the truth row L(theta, phi = 0) from the next-event estimate along the
    normal (module docstring); :func:`phi0_row_binned` gives the same row from the bins.
    Bin edges: theta uniform on [0, pi], u = sin^2(phi) uniform on [0, 1], psi uniform on [0, pi].
    """
    radiance: np.ndarray
    radiance_se: np.ndarray
    inner: np.ndarray
    inner_se: np.ndarray
    single: np.ndarray
    single_se: np.ndarray
    phi0: np.ndarray
    phi0_se: np.ndarray
    energy: Energy
    albedo: float
    g: float
    eta: float
    optical_radius: float
    n_photons: int
    seed: int

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.radiance.shape

    def theta_centres_rad(self) -> np.ndarray:
        n = self.shape[0]
        return (np.arange(n) + 0.5) * np.pi / n

    def u_centres(self) -> np.ndarray:
        n = self.shape[1]
        return (np.arange(n) + 0.5) / n

    def psi_centres_rad(self) -> np.ndarray:
        n = self.shape[2]
        return (np.arange(n) + 0.5) * np.pi / n


def _bin_measure_sphere(n_theta, n_u, n_psi) -> np.ndarray:
    """2 x (cos theta_lo - cos theta_hi) x du x dpsi per bin: area / (pi R^2) x projected solid angle."""
    te = np.linspace(0.0, np.pi, n_theta + 1)
    dcos = np.cos(te[:-1]) - np.cos(te[1:])
    return (2.0 * dcos)[:, None, None] * (1.0 / n_u) * (np.pi / n_psi) * np.ones((1, n_u, n_psi))


def simulate_sphere(*, albedo: float, g: float, eta: float, optical_radius: float, n_photons: int,
                    seed: int = 1, n_theta: int = 45, n_u: int = 12, n_psi: int = 8,
                    n_batches: int = 16) -> SphereTable:
    """Trace ``n_photons`` through a sphere of radius ``optical_radius`` mean free paths (R sigma_t).

    Parameters
    ----------
    albedo : float
        sigma_s / sigma_t.
    g : float
        Henyey-Greenstein anisotropy, 0..0.95.
    eta : float
        Index of refraction of the medium (outside 1).
    seed : int
        The run is a deterministic function of its arguments.

    Returns
    -------
    SphereTable
    """
    _check_medium(albedo, g, eta)
    if not optical_radius > 0:
        raise ValueError(f"optical_radius: expected > 0, got {optical_radius}")
    if n_photons < n_batches or n_batches < 2:
        raise ValueError(f"n_photons: expected >= n_batches >= 2, got {n_photons}, {n_batches}")
    shape = (n_batches, n_theta, n_u, n_psi)
    tl, ti, t1 = np.zeros(shape), np.zeros(shape), np.zeros(shape)
    tn = np.zeros((n_batches, n_theta))
    e = np.zeros((n_batches, _N_E))
    _sphere(int(n_photons), int(seed), float(albedo), float(g), float(eta), float(optical_radius),
                n_theta, n_u, n_psi, n_batches, MAX_COLLISIONS, tl, ti, t1, tn, e)
    meas = _bin_measure_sphere(n_theta, n_u, n_psi)
    out = {}
    for name, t in (("radiance", tl), ("inner", ti), ("single", t1)):
        m, s = _mean_se(t, n_photons)
        out[name], out[name + "_se"] = m / meas, s / meas
    # the normal-direction estimate: radiance inside along the normal, then out through T(0) / eta^2
    # (radiance theorem), with the ray's reflection at the antipode (R0 e^{-2R}) summed as a series
    te = np.linspace(0.0, np.pi, n_theta + 1)
    dcos = np.cos(te[:-1]) - np.cos(te[1:])
    m, s = _mean_se(tn, n_photons)
    m, s = m / (2.0 * dcos), s / (2.0 * dcos)
    r0 = ((eta - 1.0) / (eta + 1.0)) ** 2
    q = r0 * math.exp(-2.0 * optical_radius)
    k = (1.0 - r0) / eta ** 2 / (1.0 - q * q)
    out["phi0"] = k * (m + q * m[::-1])
    out["phi0_se"] = k * np.sqrt(s ** 2 + (q * s[::-1]) ** 2)
    return SphereTable(**out, energy=_energy(e, n_photons), albedo=float(albedo), g=float(g), eta=float(eta),
                       optical_radius=float(optical_radius), n_photons=int(n_photons), seed=int(seed))


def phi0_row_binned(table: SphereTable, eta: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The truth row L(theta, phi = 0) per theta bin, and its standard error (module docstring).

    The azimuth-averaged L / T of u bins 0 and 1 (averages at u = du/2 and 3 du/2) extrapolated to
    u = 0 along their line, 1.5 y0 - 0.5 y1, times T(0) = 1 - ((eta - 1) / (eta + 1))^2. Bias
    bounded by (2/3) |c| du^2 for a row with curvature c in u. Batches are not kept in the table, so
    the standard error treats the two bins as independent (they hold disjoint photon exits).
    """
    eta = table.eta if eta is None else eta
    t0 = 1.0 - ((eta - 1.0) / (eta + 1.0)) ** 2
    y0 = table.inner[:, 0, :].mean(axis=1)
    y1 = table.inner[:, 1, :].mean(axis=1)
    s0 = np.sqrt(np.sum(table.inner_se[:, 0, :] ** 2, axis=1)) / table.shape[2]
    s1 = np.sqrt(np.sum(table.inner_se[:, 1, :] ** 2, axis=1)) / table.shape[2]
    return t0 * (1.5 * y0 - 0.5 * y1), t0 * np.sqrt((1.5 * s0) ** 2 + (0.5 * s1) ** 2)


@dataclass(frozen=True)
class SlabResult:
    """A slab lit by a collimated beam at incidence ``cos_incidence``, per unit incident power.

    ``diffuse_reflectance``: scattered light leaving the lit face; ``diffuse_transmittance``:
    scattered light leaving the far face; ``unscattered_*``: the ballistic parts (entry specular
    excluded). ``radiance`` (n_u, n_psi): reflected radiance of the scattered light for unit
    irradiance E0 on the beam's cross-section (so the surface receives E0 cos(theta_i)); ``single``
    its once-scattered part. Bins as for the sphere; psi from the tangential direction towards the
    light.
    """
    diffuse_reflectance: float
    diffuse_reflectance_se: float
    diffuse_transmittance: float
    diffuse_transmittance_se: float
    unscattered_reflectance: float
    unscattered_transmittance: float
    radiance: np.ndarray
    radiance_se: np.ndarray
    single: np.ndarray
    single_se: np.ndarray
    energy: Energy
    n_photons: int
    seed: int


def simulate_slab(*, albedo: float, g: float, eta: float, optical_thickness: float = math.inf,
                  cos_incidence: float = 1.0, n_photons: int, seed: int = 1, n_u: int = 12, n_psi: int = 8,
                  n_batches: int = 16) -> SlabResult:
    """Trace ``n_photons`` through a slab ``optical_thickness`` mean free paths thick (inf: semi-infinite)."""
    _check_medium(albedo, g, eta)
    if not optical_thickness > 0:
        raise ValueError(f"optical_thickness: expected > 0, got {optical_thickness}")
    if not 0.0 < cos_incidence <= 1.0:
        raise ValueError(f"cos_incidence: expected 0 < c <= 1, got {cos_incidence}")
    if n_photons < n_batches or n_batches < 2:
        raise ValueError(f"n_photons: expected >= n_batches >= 2, got {n_photons}, {n_batches}")
    tr, t1 = np.zeros((n_batches, n_u, n_psi)), np.zeros((n_batches, n_u, n_psi))
    e = np.zeros((n_batches, _N_E))
    _slab(int(n_photons), int(seed), float(albedo), float(g), float(eta), float(optical_thickness),
              float(cos_incidence), n_u, n_psi, n_batches, MAX_COLLISIONS, tr, t1, e)
    meas = (1.0 / n_u) * (np.pi / n_psi) / cos_incidence
    r, rs = _mean_se(tr, n_photons)
    r1, r1s = _mean_se(t1, n_photons)
    refl_b = e[:, _E_LEAVE] - e[:, _E_TRANS] - e[:, _E_UNSC]
    trans_b = e[:, _E_TRANS] - e[:, _E_TRANS_UNSC]
    rd, rds = _mean_se(refl_b, n_photons)
    td, tds = _mean_se(trans_b, n_photons)
    en = _energy(e, n_photons)
    return SlabResult(diffuse_reflectance=float(rd), diffuse_reflectance_se=float(rds),
                      diffuse_transmittance=float(td), diffuse_transmittance_se=float(tds),
                      unscattered_reflectance=en.unscattered, unscattered_transmittance=en.transmitted_unscattered,
                      radiance=r / meas, radiance_se=rs / meas, single=r1 / meas, single_se=r1s / meas,
                      energy=en, n_photons=int(n_photons), seed=int(seed))


#: relative smoothing strengths across theta that :func:`smooth_inner` chooses among (by generalised cross-validation)
THETA_SMOOTH_LAMBDAS = tuple(10.0 ** np.arange(-2.0, 2.51, 0.5))
_SMOOTHED: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}      # smooth_inner's results by input
#: smooth_inner's weighting of the cells within a theta bin
SMOOTH_WEIGHTS = ("pooled", "cell")


def smooth_inner(inner: np.ndarray, inner_se: np.ndarray, phi0: np.ndarray, eta: float, *,
                 n_cos: int = 3, n_poly: int = 4, across_theta: bool = True,
                 weights: str = "pooled") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A smooth L / T table on the bin centres, fitted to the noisy bins, pinned to the truth row at phi = 0.

    ``across_theta`` (default): the form below with its coefficients smooth across theta and regular
    at the poles (:func:`_smooth_across_theta`); ``False``: each theta bin fitted on its own, as below.

    ``weights`` (:data:`SMOOTH_WEIGHTS`): ``"pooled"`` (default), every cell of a theta bin weighted
    alike, by the RMS of the bin's standard errors; ``"cell"``, each cell by its own standard error,
    as the tables were smoothed before. A tally's standard error grows with its value, so a cell that
    fluctuated low claims a larger weight: against an independent run of 10 x the photons the
    cell-weighted fit read 1-2 % low in mid-theta and 4-17 % low in the 3 bins at each pole (~60 %
    noise a cell there), the pooled one within 0-3 % (tests/acquire/test_mc_tables.py).

    Per theta bin, weighted least squares (weights 1 / SE^2, the SE per ``weights``) of

        L / T (u, psi) = sum_{m < n_cos} cos(m psi) u^(m/2) sum_{n < n_poly} c_mn u^n,

    with c_00 = phi0 / T(0) fixed: the azimuthal terms vanish at the normal like sin(phi)^m (there
    is no azimuth at phi = 0) and the row at phi = 0 is the next-event truth, so a camera looking
    along the normal sees exactly the truth row. The psi basis is averaged over each psi bin (the
    tally holds bin averages), u is taken at the bin centres. The fit cuts the bins' noise (12 x 8
    cells to 11 numbers per theta bin: about 3 x less noise) and its residual says whether the
    form holds: ``chi2`` (n_theta,) is the reduced chi-square per theta bin (about 1 when the
    model fits within the noise).

    Parameters
    ----------
    inner, inner_se : (n_theta, n_u, n_psi)
    phi0 : (n_theta,)
        The truth row L(theta, phi = 0) (outside, with T(0)).

    Returns
    -------
    smooth : (n_theta, n_u, n_psi) L / T at the bin centres
    chi2 : (n_theta,) reduced chi-square (NaN where a theta bin has no data)
    coef : (n_theta, n_cos * n_poly - 1) the c_mn but c_00, in :func:`smooth_basis`'s order
    """
    if weights not in SMOOTH_WEIGHTS:
        raise ValueError(f"weights: expected one of {', '.join(SMOOTH_WEIGHTS)}, got {weights!r}")
    nt, nu, npsi = inner.shape
    t0 = 1.0 - ((eta - 1.0) / (eta + 1.0)) ** 2
    u = (np.arange(nu) + 0.5) / nu
    pe = np.linspace(0.0, np.pi, npsi + 1)
    pc = 0.5 * (pe[:-1] + pe[1:])
    uu, pp = np.meshgrid(u, pc, indexing="ij")
    a_fit = smooth_basis(uu.ravel(), pp.ravel(), n_cos=n_cos, n_poly=n_poly, psi_bin_width=pe[1] - pe[0])
    a_eval = smooth_basis(uu.ravel(), pp.ravel(), n_cos=n_cos, n_poly=n_poly)
    if across_theta:
        # the same table is smoothed again by every session (and test) that renders it: keep the last results
        key = hashlib.sha1(b"".join(np.ascontiguousarray(x, dtype=np.float64).tobytes()
                                    for x in (inner, inner_se, phi0, [eta, n_cos, n_poly]))).hexdigest() + weights
        if key not in _SMOOTHED:
            if len(_SMOOTHED) >= 256:
                _SMOOTHED.pop(next(iter(_SMOOTHED)))
            _SMOOTHED[key] = _smooth_across_theta(inner, inner_se, phi0 / t0, a_fit, a_eval, n_cos, n_poly,
                                                  weights=weights)
        return tuple(x.copy() for x in _SMOOTHED[key])        # type: ignore[return-value]
    smooth = np.empty_like(inner, dtype=np.float64)
    chi2 = np.full(nt, np.nan)
    coefs = np.zeros((nt, a_fit.shape[1]))
    for i in range(nt):
        y = inner[i].astype(np.float64).ravel()
        s = inner_se[i].astype(np.float64).ravel()
        base = phi0[i] / t0
        pos = s[s > 0]
        if pos.size < a_fit.shape[1] + 1:
            smooth[i] = base
            continue
        w = _cell_weights(s, pos, weights)
        coef, *_ = np.linalg.lstsq(a_fit * w[:, None], (y - base) * w, rcond=None)
        coefs[i] = coef
        smooth[i] = (base + a_eval @ coef).reshape(nu, npsi)
        r = ((y - base - a_fit @ coef) * w)
        chi2[i] = float(np.sum(r * r) / max(y.size - a_fit.shape[1], 1))
    return smooth, chi2, coefs


def _cell_weights(s: np.ndarray, pos: np.ndarray, weights: str) -> np.ndarray:
    """The least-squares weights (1 / SE) of one theta bin's cells (``s`` their SEs, ``pos`` the positive ones)."""
    if weights == "pooled":
        return np.full(s.shape, 1.0 / math.sqrt(float(np.mean(pos ** 2))))
    return 1.0 / np.maximum(s, 0.5 * np.median(pos))             # empty cells: weight of a typical cell


def _smooth_across_theta(inner, inner_se, base, a_fit, a_eval, n_cos, n_poly, *, weights: str = "pooled"):
    """:func:`smooth_inner`'s form fitted to every theta bin at once, its coefficients smooth in theta.

    Each bin's 300k-photon cells carry ~11 % noise (the first and last bins, of tiny solid angle,
    ~60 %); fitted bin by bin the form keeps a third of it, which a rendered sphere then shows as
    a fixed pattern along theta. Here c_mn(theta_i) = base_i sin(theta_i)^m e_mn,i: relative to the
    truth row (so the smoothness is of the shape, not of the level), and the azimuthal terms vanish
    like sin^m at the poles, where the normal is along the light and there is no azimuth to depend
    on (the regularity of a smooth function of direction). The e are smooth across theta: a penalty
    lambda' sum (e_{i+1} - 2 e_i + e_{i-1})^2 per coefficient, lambda' = lambda tr(M) / tr(P), lambda
    among THETA_SMOOTH_LAMBDAS by generalised cross-validation (the data choose how smooth). Bins
    without data are filled by the penalty from their neighbours. chi2 per bin: its weighted residual
    over its cells less its share of the fit's effective parameters. ``weights`` as :func:`smooth_inner`'s.
    """
    from scipy.linalg import solveh_banded

    nt, nu, npsi = inner.shape
    k = a_fit.shape[1]
    mcol = np.array([m for m in range(n_cos) for n in range(n_poly) if not (m == 0 and n == 0)])
    th = (np.arange(nt) + 0.5) * np.pi / nt
    scale = base[:, None] * np.sin(th)[:, None] ** mcol[None, :]            # (nt, k): c = scale * e
    blocks = np.zeros((nt, k, k))
    rhs = np.zeros((nt, k))
    rr0 = np.zeros(nt)
    cells = np.zeros(nt)
    has = np.zeros(nt, dtype=bool)
    for i in range(nt):
        y = inner[i].astype(np.float64).ravel()
        s = inner_se[i].astype(np.float64).ravel()
        pos = s[s > 0]
        if pos.size < k + 1 or not base[i] > 0:
            continue
        w = _cell_weights(s, pos, weights)
        aw = a_fit * scale[i][None, :] * w[:, None]
        r = (y - base[i]) * w
        blocks[i], rhs[i], rr0[i], cells[i] = aw.T @ aw, aw.T @ r, r @ r, y.size
        has[i] = True
    n = nt * k
    m_full = np.zeros((n, n))
    for i in range(nt):
        m_full[i * k:(i + 1) * k, i * k:(i + 1) * k] = blocks[i]
    d = np.zeros((nt - 2, nt))
    for i in range(nt - 2):
        d[i, i:i + 3] = (1.0, -2.0, 1.0)
    p_full = np.kron(d.T @ d, np.eye(k))
    tr_m = max(float(np.trace(m_full)), 1e-300)
    ridge = 1e-10 * tr_m / n                               # keeps a bin without data (and a zero scale) defined
    bw = 3 * k                                             # the band: a bin couples to two neighbours
    b = rhs.ravel()
    best: tuple[float, np.ndarray, np.ndarray] | None = None
    for lam in THETA_SMOOTH_LAMBDAS:
        a = m_full + (lam * tr_m / np.trace(p_full)) * p_full + ridge * np.eye(n)
        band = np.zeros((bw, n))                           # upper form for solveh_banded
        for j in range(bw):
            band[bw - 1 - j, j:] = np.diagonal(a, j)
        sol = solveh_banded(band, np.column_stack([b, m_full]), check_finite=False)
        e, h = sol[:, 0], sol[:, 1:]
        rss = float(np.sum(rr0) - 2.0 * e @ b + e @ m_full @ e)
        dof = float(np.trace(h))
        total = float(np.sum(cells))
        gcv = total * rss / max(total - dof, 1.0) ** 2
        if best is None or gcv < best[0]:
            best = (gcv, e, np.diag(h))
    assert best is not None
    _, e, hdiag = best
    coef = scale * e.reshape(nt, k)
    smooth = base[:, None, None] + (coef @ a_eval.T).reshape(nt, nu, npsi)
    chi2 = np.full(nt, np.nan)
    for i in range(nt):
        if not has[i]:
            continue
        ei = e[i * k:(i + 1) * k]
        res = float(rr0[i] - 2.0 * ei @ rhs[i] + ei @ blocks[i] @ ei)
        chi2[i] = res / max(cells[i] - float(np.sum(hdiag[i * k:(i + 1) * k])), 1.0)
    return smooth, chi2, coef


def smooth_basis(u, psi_rad, *, n_cos: int = 3, n_poly: int = 4, psi_bin_width: float | None = None) -> np.ndarray:
    """The terms of :func:`smooth_inner`'s form at (u, psi), (N, n_cos * n_poly - 1), the constant left out.

    ``psi_bin_width``: average cos(m psi) over a bin of that width centred on psi (the tally's bins).
    """
    u = np.asarray(u, dtype=np.float64).ravel()
    psi = np.asarray(psi_rad, dtype=np.float64).ravel()
    cols = []
    for m in range(n_cos):
        if m == 0:
            c = np.ones_like(psi)
        elif psi_bin_width:
            h = 0.5 * psi_bin_width
            c = (np.sin(m * (psi + h)) - np.sin(m * (psi - h))) / (m * psi_bin_width)
        else:
            c = np.cos(m * psi)
        for n in range(n_poly):
            if m == 0 and n == 0:
                continue
            cols.append(u ** (0.5 * m + n) * c)
    return np.stack(cols, axis=1)
