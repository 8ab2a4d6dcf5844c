"""Monte Carlo tables on disk, the model that interpolates them, and the simulated rig on that physics."""
from __future__ import annotations

import json
import math
from dataclasses import asdict

import numpy as np
import pytest

from acquire.engine import run_capture
from core.errors import UserError
from acquire.plan import plan_session
from acquire.session import read_session, write_session
from acquire.sim import mctable
from core import mc
from acquire.sim.media import MEDIA, medium
from acquire.sim.mctable import TABLE_DIR, load_radiance, read_tables
from acquire.sim.rig import MC_TRUTH_RADII_MM, SIM_FILE, SimConfig, load_sim_config, make_sim_rig
from core.fresnel import fresnel_transmittance
from tools import make_mc_tables


@pytest.fixture(scope="module")
def tiny_tables(tmp_path_factory):
    """A table made by the script itself: one radius, few photons (the format, not the physics)."""
    out = tmp_path_factory.mktemp("mc_tables")
    assert make_mc_tables.main(["--medium", "ketchup", "--radii", "15", "--photons", "4000",
                                "--slab-photons", "2000", "--out", str(out)]) == 0
    return out


def test_script_writes_a_table_with_its_provenance(tiny_tables):
    header, arrays = read_tables(tiny_tables / "ketchup.npz")
    assert header["medium"] == "ketchup" and header["radii_mm"] == [15.0]
    assert header["version"] == mc.VERSION and header["eta"] == 1.3
    assert all(header["runs"][f"r15_c{c}"]["photons"] == 4000 for c in range(3))
    assert all(abs(header["runs"][f"r15_c{c}"]["balance"]) < 1e-9 for c in range(3))
    assert arrays["r15_c0_inner"].shape == (45, 12, 8)
    # a second run adding a radius keeps the first
    assert make_mc_tables.main(["--medium", "ketchup", "--radii", "20", "--photons", "2000",
                                "--slab-photons", "1000", "--out", str(tiny_tables)]) == 0
    header2, arrays2 = read_tables(tiny_tables / "ketchup.npz")
    assert header2["radii_mm"] == [15.0, 20.0]
    assert np.array_equal(arrays2["r15_c1_phi0"], arrays["r15_c1_phi0"])


def test_model_interpolates_the_table_at_bin_centres(tiny_tables):
    """At (theta, u, psi) bin centres the model returns the tabulated L / T times T(phi) exactly."""
    m = load_radiance("ketchup", 15, tiny_tables, smooth=False)
    nt, nu, npsi = m.inner.shape[1:]
    it, iu, ip = np.meshgrid(np.arange(nt), np.arange(nu), np.arange(npsi), indexing="ij")
    th = (it + 0.5) * np.pi / nt
    phi = np.arcsin(np.sqrt((iu + 0.5) / nu))
    psi = (ip + 0.5) * np.pi / npsi
    n = np.broadcast_to([0.0, 0.0, 1.0], th.shape + (3,))
    l = np.stack([np.sin(th), np.zeros_like(th), np.cos(th)], axis=-1)          # tangential part along +x
    v = np.stack([np.sin(phi) * np.cos(psi), np.sin(phi) * np.sin(psi), np.cos(phi)], axis=-1)
    got = m.radiance_vectors(n, l, v)
    want = np.moveaxis(m.inner, 0, -1) * fresnel_transmittance(np.cos(phi), m.eta)[..., None]
    atol = 1e-9 * float(want.max())
    np.testing.assert_allclose(got, np.maximum(want, 0.0), rtol=1e-9, atol=atol)
    # mirror symmetry psi -> -psi and the truth row on its centres
    v2 = v * np.array([1.0, -1.0, 1.0])
    np.testing.assert_allclose(m.radiance_vectors(n, l, v2), got, rtol=1e-9, atol=atol)
    np.testing.assert_allclose(m.profile_phi0((np.arange(nt) + 0.5) * np.pi / nt), m.phi0.T, rtol=1e-12)
    assert m.eta == 1.3


def test_smoothed_table_recovers_a_known_field_and_pins_the_truth_row():
    """Bins of a known smooth L / T (bin-averaged in psi, noise of known SE added) -> the fit.

    Truth per theta bin: a + b u + c u^2 + sqrt(u) (d + e u) cos psi + f u cos 2 psi. With 5 %
    noise per cell the fit's error at the centres is 1.5 % RMS (11 parameters from 96 cells; up to
    ~10 % at a few end cells of u and psi, where the polynomial extrapolates): tolerance 2 % RMS,
    0.45 x the raw noise, 12 % worst, and the truth row read along the normal.
    """
    rng = np.random.default_rng(11)
    nt, nu, npsi, eta = 6, 12, 8, 1.44
    t0 = 1 - ((eta - 1) / (eta + 1)) ** 2
    u = (np.arange(nu) + 0.5) / nu
    pe = np.linspace(0, np.pi, npsi + 1)
    pc = 0.5 * (pe[1:] + pe[:-1])
    c1 = (np.sin(pe[1:]) - np.sin(pe[:-1])) / (pe[1] - pe[0])
    c2 = (np.sin(2 * pe[1:]) - np.sin(2 * pe[:-1])) / (2 * (pe[1] - pe[0]))
    coef = rng.uniform([1.0, -0.3, -0.2, -0.3, -0.1, -0.1], [2.0, 0.3, 0.2, 0.3, 0.1, 0.1], size=(nt, 6))
    def field(cos1, cos2):
        a, b, c, d, e, f = (coef[:, k, None, None] for k in range(6))
        uu = u[None, :, None]
        return a + b * uu + c * uu ** 2 + np.sqrt(uu) * (d + e * uu) * cos1 + f * uu * cos2
    binned, exact = field(c1, c2), field(np.cos(pc), np.cos(2 * pc))
    se = 0.05 * binned
    noisy = binned + rng.normal(size=binned.shape) * se
    smooth, chi2, fitted = mc.smooth_inner(noisy, se, coef[:, 0] * t0, eta, across_theta=False)
    err = np.abs(smooth - exact) / coef[:, 0, None, None]
    raw = np.sqrt(np.mean(((noisy - binned) / coef[:, 0, None, None]) ** 2))
    rms = np.sqrt(np.mean(err ** 2))
    assert rms < 0.02 and rms < 0.45 * raw and err.max() < 0.12
    assert np.all((chi2 > 0.6) & (chi2 < 1.5))
    # a model along the normal reads the truth row (u -> 0 along the fitted line)
    model = mctable.TabulatedRadiance(inner=np.stack([smooth] * 3), phi0=np.stack([coef[:, 0] * t0] * 3), eta=eta,
                                      coef=np.stack([fitted] * 3))
    th = (np.arange(nt) + 0.5) * np.pi / nt
    n = np.broadcast_to([0.0, 0.0, 1.0], (nt, 3))
    l = np.stack([np.sin(th), 0 * th, np.cos(th)], axis=-1)
    np.testing.assert_allclose(model.radiance_vectors(n, l, n)[:, 0], model.profile_phi0(th)[:, 0], rtol=1e-12)
    # and at the bin centres it is the smoothed table
    it, iu, ip = np.meshgrid(np.arange(nt), np.arange(nu), np.arange(npsi), indexing="ij")
    phi = np.arcsin(np.sqrt(u[iu]))
    nn = np.broadcast_to([0.0, 0.0, 1.0], it.shape + (3,))
    ll = np.stack([np.sin(th[it]), 0 * phi, np.cos(th[it])], axis=-1)
    vv = np.stack([np.sin(phi) * np.cos(pc[ip]), np.sin(phi) * np.sin(pc[ip]), np.cos(phi)], axis=-1)
    got = model.radiance_vectors(nn, ll, vv)[..., 0] / fresnel_transmittance(np.cos(phi), eta)
    np.testing.assert_allclose(got, np.maximum(smooth, 0), rtol=1e-9)


def _pole_regular_field(nt=45, nu=12, npsi=8, seed=5):
    """A known smooth L / T on the tally's bins: coefficients smooth in theta, the azimuthal ones ~ sin^m
    (the field a real medium has), noise of the tally's shape (SE ~ 1 / sqrt(the bin's solid angle))."""
    rng = np.random.default_rng(seed)
    th = (np.arange(nt) + 0.5) * np.pi / nt
    u = (np.arange(nu) + 0.5) / nu
    pe = np.linspace(0, np.pi, npsi + 1)
    pc = 0.5 * (pe[1:] + pe[:-1])
    c1 = (np.sin(pe[1:]) - np.sin(pe[:-1])) / (pe[1] - pe[0])
    level = np.exp(-1.5 * th)                                        # the truth row's decay, 1 -> 0.009
    a, b = -0.25 + 0.1 * np.cos(th), 0.1 * np.sin(2 * th)           # m = 0: u, u^2
    d = 0.2 * np.sin(th) * (1.0 + 0.3 * np.cos(th))                 # m = 1: sqrt(u) cos psi
    def field(cos1):
        return level[:, None, None] * (1.0 + a[:, None, None] * u[None, :, None] + b[:, None, None] * u[None, :, None] ** 2
                                       + d[:, None, None] * np.sqrt(u)[None, :, None] * cos1)
    binned, exact = field(c1[None, None, :]), field(np.cos(pc)[None, None, :])
    se = 0.11 * binned * np.sqrt(np.mean(np.sin(th)) / np.sin(th))[:, None, None]
    return binned + rng.normal(size=binned.shape) * se, se, exact, level


def test_smoothing_across_theta_recovers_a_pole_regular_field_better_than_bin_by_bin():
    """Known truth: a field smooth in theta with the azimuth vanishing at the poles, noise of the tally's
    shape (11 % a cell on average, ~60 % in the end bins; 14 % RMS in all). Bin by bin the fit leaves 4.8 % RMS
    (measured; 10 % in the 3 end bins each side), across theta 1.0 % (0.7 %): tolerance 2 %, and at most 0.5 x
    bin by bin, the end bins included."""
    eta = 1.44
    t0 = 1 - ((eta - 1) / (eta + 1)) ** 2
    noisy, se, exact, level = _pole_regular_field()
    per_bin, _, _ = mc.smooth_inner(noisy, se, level * t0, eta, across_theta=False)
    across, chi2, coef = mc.smooth_inner(noisy, se, level * t0, eta)
    rel = lambda m, sl=slice(None): float(np.sqrt(np.mean(((m - exact) / level[:, None, None])[sl] ** 2)))
    ends = np.r_[0:3, 42:45]
    assert rel(across) < 0.02 and rel(across) < 0.5 * rel(per_bin)
    assert rel(across, ends) < 0.5 * rel(per_bin, ends)
    assert np.all(np.isfinite(chi2)) and 0.8 < np.median(chi2) < 1.2
    # along the normal the model reads the truth row, through the coefficients the rig uses
    model = mctable.TabulatedRadiance(inner=np.stack([across] * 3), phi0=np.stack([level * t0] * 3), eta=eta,
                                      coef=np.stack([coef] * 3))
    th = (np.arange(45) + 0.5) * np.pi / 45
    n = np.broadcast_to([0.0, 0.0, 1.0], (45, 3))
    l = np.stack([np.sin(th), 0 * th, np.cos(th)], axis=-1)
    np.testing.assert_allclose(model.radiance_vectors(n, l, n)[:, 0], model.profile_phi0(th)[:, 0], rtol=1e-12)


HI_PHOTONS = TABLE_DIR.parents[2] / "tests" / "data" / "mc_hi"


@pytest.mark.parametrize("medium_name", ["skin1", "wax"])
def test_smoothing_across_theta_is_closer_to_an_independent_run_of_ten_times_the_photons(medium_name):
    """Truth: the same spheres traced again with 3M photons a channel and another seed
    (tests/data/mc_hi/, made by ``tools/make_mc_tables.py --medium M --radii R --photons 3000000 --seed 777``;
    3.5 % noise a cell). Error of the committed 300k-photon table's smooth field against its bins, net of
    their noise (relative RMS where the truth row is >= 5 % of its maximum), both fits with pooled weights.
    Measured: bin by bin 4.3-8.5 %, across theta 0-2.9 %, 0-0.34 x (mean 0.21; with cell weights, as the
    tables were first smoothed, 5.3-13.4 % and 1.5-10.7 %, mean 0.65 x): asserted across theta below 4 %,
    below 0.5 x in every channel, mean below 0.35."""
    hi_header, hi = read_tables(HI_PHOTONS / f"{medium_name}.npz")
    header, arrays = read_tables(mctable.table_path(medium_name))
    assert hi_header["medium"] == header["medium"] and hi_header["bins"] == header["bins"]
    ratios = []
    for r in hi_header["radii_mm"]:
        key = mctable.radius_key(r)
        for c in range(3):
            assert hi_header["runs"][f"{key}_c{c}"]["seed"] != header["runs"][f"{key}_c{c}"]["seed"]
            inner, se, p0 = (arrays[f"{key}_c{c}_{k}"] for k in ("inner", "inner_se", "phi0"))
            ref, ref_se = hi[f"{key}_c{c}_inner"].astype(float), hi[f"{key}_c{c}_inner_se"].astype(float)
            sel = (p0 >= 0.05 * p0.max())[:, None, None] & (ref_se > 0)
            def err(model):
                d = (model - ref)[sel]
                return math.sqrt(max(np.mean(d ** 2) - np.mean(ref_se[sel] ** 2), 0.0) / np.mean(ref[sel] ** 2))
            bin_err = err(mc.smooth_inner(inner, se, p0, header["eta"], across_theta=False)[0])
            across_err = err(mc.smooth_inner(inner, se, p0, header["eta"])[0])
            assert across_err < 0.04, (r, c, across_err)
            ratios.append(across_err / bin_err)
    assert max(ratios) < 0.5 and np.mean(ratios) < 0.35, ratios


@pytest.mark.parametrize("medium_name", ["skin1", "wax"])
def test_pooled_weights_do_not_read_low_where_a_cell_weighted_fit_does(medium_name):
    """Truth: the 3M-photon runs of tests/data/mc_hi (above). A tally's standard error grows with its value,
    so weighting each cell by its own SE favours the cells that fluctuated low. Bias of the smooth field
    (sum(model - truth) / sum(truth)) in the 3 theta bins at the lit pole (~60 % noise a cell) and in bins 5-29;
    measured with cell weights -1.9 to -16.6 % at the pole and -0.7 to -2.3 % mid-theta, with pooled weights
    -3.0 to +2.3 % and -0.2 to +0.7 %: asserted |pole| < 4 % and |mid| < 1 % pooled, and the cell-weighted
    mid-theta bias below -0.5 % in every case (the defect the pooling removes)."""
    hi_header, hi = read_tables(HI_PHOTONS / f"{medium_name}.npz")
    header, arrays = read_tables(mctable.table_path(medium_name))
    for r in hi_header["radii_mm"]:
        key = mctable.radius_key(r)
        for c in range(3):
            inner, se, p0 = (arrays[f"{key}_c{c}_{k}"] for k in ("inner", "inner_se", "phi0"))
            ref = hi[f"{key}_c{c}_inner"].astype(float)
            bias = {}
            for w in ("pooled", "cell"):
                m = mc.smooth_inner(inner, se, p0, header["eta"], weights=w)[0]
                bias[w] = [float(np.sum((m - ref)[rows]) / np.sum(ref[rows])) for rows in (slice(0, 3), slice(5, 30))]
            assert abs(bias["pooled"][0]) < 0.04 and abs(bias["pooled"][1]) < 0.01, (r, c, bias)
            assert bias["cell"][1] < -0.005, (r, c, bias)


def test_sessions_simulated_before_the_smoothing_key_keep_their_rendering(tmp_path):
    """A Monte Carlo session whose simulation.json has no ``mc_smoothing`` renders bin by bin, as it was
    made; one that recorded "theta" (cell weights) keeps it; a new one records "theta-pooled"; anything
    else is a one-line error naming the key."""
    assert SimConfig.from_json({"physics": "mc"}).mc_smoothing == "bin"
    assert SimConfig.from_json({"physics": "mc", "mc_smoothing": "theta"}).mc_smoothing == "theta"
    assert SimConfig(physics="mc").mc_smoothing == "theta-pooled"
    from acquire.sim.rig import sim_json
    assert sim_json(SimConfig(physics="mc"))["mc_smoothing"] == "theta-pooled"
    assert "mc_smoothing" not in sim_json(SimConfig())              # a dipole world's file stays as it was
    from acquire.sim.mccache import TableSource
    with pytest.raises(UserError, match=r"simulation.json: mc_smoothing: expected one of theta-pooled, theta, bin, "
                                        r"got 'spline'"):
        TableSource("wax", smoothing="spline")
    a = TableSource("wax", photons=0).radiance(25)
    b = TableSource("wax", photons=0, smoothing="bin").radiance(25)
    c = TableSource("wax", photons=0, smoothing="theta").radiance(25)
    assert not np.allclose(a.coef, b.coef) and not np.allclose(a.coef, c.coef)
    np.testing.assert_allclose(c.coef, mctable.load_radiance("wax", 25, weights="cell").coef)
    np.testing.assert_allclose(a.phi0, b.phi0)                        # the truth row is the table's either way
    with pytest.raises(ValueError, match="weights: expected one of pooled, cell"):
        mctable.load_radiance("wax", 25, weights="poisson")


def test_missing_tables_name_the_script(tiny_tables):
    with pytest.raises(UserError, match=r"no Monte Carlo table for a 33 mm sphere.*\n.*make_mc_tables.py --medium ketchup --radii 33"):
        load_radiance("ketchup", 33, tiny_tables)
    with pytest.raises(UserError, match=r"skin2.npz: no Monte Carlo table file.*\n.*make_mc_tables.py --medium skin2"):
        load_radiance("skin2", 15, tiny_tables)


def test_media_library_converts_reduced_coefficients():
    assert {"apple", "marble", "skimmilk", "wholemilk", "skin1", "skin2", "ketchup", "potato", "wax",
            "wax_forward"} <= set(MEDIA)
    w, f = medium("wax"), medium("wax_forward")
    assert f.g >= 0.8 and f.sigma_s_prime_per_mm == w.sigma_s_prime_per_mm
    for spec in (w, f, medium("marble")):
        for c in range(3):
            albedo, st = spec.channel(c)
            # sigma_s' = sigma_s (1 - g) recovered from (albedo, sigma_t)
            assert albedo * st * (1 - spec.g) == pytest.approx(spec.sigma_s_prime_per_mm[c], rel=1e-12)
    # the wax: transport albedo >= 0.97 in every channel, >= 0.98 in red and green, transport mfp 2 mm
    s, a = np.array(w.sigma_s_prime_per_mm), np.array(w.sigma_a_per_mm)
    assert np.all(s / (s + a) > 0.97) and np.all((s / (s + a))[:2] > 0.98)
    assert 1.0 / (s + a)[0] == pytest.approx(2.0)
    with pytest.raises(ValueError, match="medium: expected one of"):
        medium("jelly")


def test_old_simulation_files_stay_on_the_dipole(tmp_path):
    (tmp_path / SIM_FILE).write_text(json.dumps({"width_px": 320, "seed": 3}))
    assert load_sim_config(tmp_path).physics == "dipole"
    assert SimConfig().physics == "dipole"
    (tmp_path / SIM_FILE).write_text(json.dumps({"physics": "raytrace"}))
    with pytest.raises(UserError, match="physics: expected one of dipole, mc"):
        load_sim_config(tmp_path)


def test_sim_rig_renders_from_the_committed_wax_tables(tmp_path):
    """A 2-sphere session on Monte Carlo physics: shots are rendered, truth.json holds the MC rows."""
    assert (TABLE_DIR / "wax.npz").exists(), "run: python tools/make_mc_tables.py --medium wax"
    write_session(plan_session(tmp_path, radii_mm=(15, 50), exposures_s=(0.25,), darks=0))
    s = read_session(tmp_path)
    cfg = SimConfig(width_px=320, seed=4, physics="mc", mc_medium="wax")
    assert run_capture(make_sim_rig(s, cfg), s).status == "complete"
    truth = json.loads((tmp_path / "truth.json").read_text())
    assert truth["physics"] == "mc" and truth["medium"] == "wax" and truth["eta"] == 1.44
    assert [r["radius_mm"] for r in truth["rows"]] == list(MC_TRUTH_RADII_MM)
    sim = json.loads((tmp_path / SIM_FILE).read_text())
    assert sim["physics"] == "mc" and sim["mc_medium"] == "wax"
    th = np.radians(truth["theta_deg"])
    for sp in truth["spheres"]:
        model = load_radiance("wax", sp["radius_mm"])
        want = model.profile_phi0(th) * asdict(cfg)["sensor"]["dn_per_radiance_s"]
        np.testing.assert_allclose(sp["profile_phi0"]["G"], want[:, 1], rtol=1e-12)
        g = np.asarray(sp["profile_phi0"]["G"])
        assert np.all(np.isfinite(g)) and g.max() > 0 and g[0] > g[-1]       # lit pole brighter than the back
    # the flat-limit row at 500 mm is darker on the back than the 15 mm sphere's (light goes round a small sphere)
    back = th > math.radians(120)
    r500 = np.asarray(truth["rows"][-1]["profile_phi0"]["G"])
    g15 = np.asarray(next(x for x in truth["spheres"] if x["radius_mm"] == 15)["profile_phi0"]["G"])
    assert np.all(r500[back] < g15[back])
    shots = sorted((tmp_path / "raw").glob("*.dng"))
    assert shots, "no shot was written"
    import rawpy
    with rawpy.imread(str(shots[0])) as raw:
        img = raw.raw_image_visible.astype(np.float64)
    assert img.max() > 2 * img.min()                                           # a lit sphere on black


def test_a_missing_medium_table_stops_the_sim_rig_in_one_line(tmp_path):
    """With tables made on demand switched off (mc_photons 0); by default one is traced instead
    (tests/acquire/test_mc_default.py)."""
    write_session(plan_session(tmp_path, radii_mm=(15,), exposures_s=(0.25,), darks=0))
    s = read_session(tmp_path)
    cfg = SimConfig(width_px=320, physics="mc", mc_medium="skin2", mc_tables_dir=str(tmp_path / "none"),
                    mc_photons=0)
    with pytest.raises(UserError, match="skin2.npz: no Monte Carlo table file"):
        make_sim_rig(s, cfg)


def test_wax_tables_follow_the_dipole_in_trend():
    """The committed wax truth rows against the dipole (Jensen 2001 on the sphere), same medium.

    Deep diffusion (transport albedo 0.97-0.99, radii 1.5-50 diffusion lengths): the MC row is
    10-25 % brighter than the dipole at the lit pole (the dipole's radiance (1/pi) Ft M misses the
    forward-peaked exit distribution and the sphere's focusing) and several times brighter on the
    dark back (the dipole uses the chord distance only). What must agree is the trend: the lit
    side's shape normalised at the pole within 15 % up to 45 deg, the pole's level within
    0-30 % above the dipole at every radius (flat limit included), and the back lighter on
    smaller spheres in both.
    """
    from core.dipole import exitance_profile
    from core.radiance import SphereRadiance

    w = medium("wax").scatter_medium()
    th = np.radians(np.arange(2.0, 180.0, 4.0))
    lit = th < np.radians(45)
    back = {}
    for r in (15, 30, 50, 500):
        m = load_radiance("wax", r).profile_phi0(th)
        t, big_m = exitance_profile(float(r), w)
        d = SphereRadiance(t, big_m, w.eta).profile_phi0(th)
        np.testing.assert_allclose((m / m[0])[lit], (d / d[0])[lit], rtol=0.15)
        assert np.all((m[0] / d[0] > 1.0) & (m[0] / d[0] < 1.3))
        back[r] = (m[th > np.radians(120)].mean(axis=0) / m[0], d[th > np.radians(120)].mean(axis=0) / d[0])
    for a, b in ((15, 30), (30, 50)):
        assert np.all(back[a][0] > back[b][0]) and np.all(back[a][1] > back[b][1])
