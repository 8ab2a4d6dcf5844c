"""The Monte Carlo surrogate of the material fit (core.mcsurrogate) against Monte Carlo runs it was not made from.

Truth: the simulated rig's committed tables (acquire/sim/mc_tables, 200-300k photons per run, their own
seeds), whose media fall between the surrogate's grid nodes in both reduced albedo and optical radius.
The surrogate's error there is its interpolation error plus the Monte Carlo noise of both.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from core import mcsurrogate as ms


def _rel_rms(pred, truth):
    sel = truth >= 0.05 * truth.max()
    return float(np.sqrt(np.mean((pred - truth)[sel] ** 2) / np.mean(truth[sel] ** 2)))


# (medium, g, eta): the committed tables' media and the surrogate that matches their phase and index
CASES = [("wax", 0.5, 1.44), ("skin1", 0.0, 1.3), ("wax_forward", 0.8, 1.44)]


@pytest.mark.parametrize("medium,g,eta", CASES)
def test_surrogate_rows_match_independent_monte_carlo(medium, g, eta):
    """Every committed radius 12-60 mm and channel (24 rows): the surrogate's row against the table's, where the
    row is >= 5 % of its maximum. The tables carry their own noise (median 0.8 / 1.0 / 2.0 % RMS a row for
    wax / skin1 / wax_forward), so the check is on the error net of it (in quadrature): median < 1.2 %
    (measured 0.8 / 0.5 / 0.2 %; 1.3 / 1.5 / 1.7 % with the surrogates at 100k / 100k / 200k photons a node,
    now 300k / 1.2M / 600k), and every row within 5.5 % (measured at most 2.0 / 1.9 / 4.6 %, the last the
    g 0.8 table's own noise: net 3.9 %)."""
    from acquire.sim.mctable import radius_key, read_tables, table_path

    if (g, eta) not in ms.available():
        pytest.fail(f"no surrogate for g {g}, eta {eta}: run tools/make_mc_surrogate.py --g {g} --eta {eta}")
    sur = ms.Surrogate.load(g, eta)
    header, arrays = read_tables(table_path(medium))
    errs, net = [], []
    for r in (12.0, 15.0, 20.0, 25.0, 30.0, 40.0, 50.0, 60.0):
        for c in range(3):
            truth = arrays[f"{radius_key(r)}_c{c}_phi0"]
            se = arrays[f"{radius_key(r)}_c{c}_phi0_se"]
            ssp, sa = header["sigma_s_prime_per_mm"][c], header["sigma_a_per_mm"][c]
            assert sur.inside(r, ssp, sa)
            e = _rel_rms(sur.row(r, ssp, sa), truth)
            noise = _rel_rms(truth + se, truth)
            errs.append(e)
            net.append(math.sqrt(max(e * e - noise * noise, 0.0)))
    assert max(errs) < 0.055 and np.median(net) < 0.012, (max(errs), np.median(net))


def test_similarity_the_row_depends_on_reduced_albedo_and_optical_radius_only():
    """Doubling sigma_s' and sigma_a and halving the radius gives the same row (the surrogate's coordinates)."""
    sur = ms.Surrogate.load(*ms.available()[0])
    a = sur.row(20.0, 0.5, 0.01)
    b = sur.row(10.0, 1.0, 0.02)
    assert np.allclose(a, b, rtol=1e-12, atol=0)


def test_outside_the_grid_is_said_and_finite():
    sur = ms.Surrogate.load(*ms.available()[0])
    for r, ssp, sa in ((1e-3, 0.5, 0.01), (1e4, 0.5, 0.01), (20.0, 0.5, 0.0), (20.0, 1e-6, 1.0)):
        assert not sur.inside(r, ssp, sa)
        v = sur.row(r, ssp, sa)
        assert np.all(np.isfinite(v)) and np.all(v >= 0)


def test_a_partial_or_foreign_file_is_refused(tmp_path):
    header = {"format": ms.FORMAT, "g": 0.5, "eta": 1.44, "one_minus_albedo": list(ms.ONE_MINUS_ALBEDO),
              "tau": list(ms.TAU), "n_theta": ms.N_THETA}
    shape = (len(ms.ONE_MINUS_ALBEDO), len(ms.TAU), ms.N_THETA)
    done = np.ones(shape[:2], bool)
    done[3, 4] = False
    path = ms.surrogate_path(0.5, 1.44, tmp_path)
    ms.write_atomic(path, header, {"phi0": np.ones(shape), "phi0_se": np.ones(shape), "done": done})
    with pytest.raises(ValueError, match="1 of .* grid nodes not computed"):
        ms.Surrogate.load(0.5, 1.44, tmp_path)
    ms.write_atomic(path, {**header, "format": "other/1"}, {"phi0": np.ones(shape)})
    with pytest.raises(ValueError, match="format 'other/1'"):
        ms.Surrogate.load(0.5, 1.44, tmp_path)
    with pytest.raises(ValueError, match="no Monte Carlo surrogate for g 0.3"):
        ms.Surrogate.load(0.3, 1.44, tmp_path)
    assert math.isfinite(ms.medium_node(0.01, 10.0, 0.5)[1])


def test_top_up_adds_photons_as_one_run_of_their_sum(tmp_path):
    """tools/make_mc_surrogate.py --top-up (tiny photon counts, the whole grid): two part files side by side, the
    second resumed, then --merge. Every node is the photon-weighted mean of the base run and a run of the missing
    photons with its own recorded seed (re-run here: equal to 1e-12), its standard error
    sqrt(N1^2 SE1^2 + N2^2 SE2^2) / (N1 + N2); the header says the new total; no seed is used twice."""
    from core import mc
    from tools import make_mc_surrogate as tool

    out = str(tmp_path)
    assert tool.main(["--g", "0.8", "--eta", "1.44", "--photons", "200", "--out", out]) == 0
    base_h, base = ms.read(ms.surrogate_path(0.8, 1.44, tmp_path))
    with pytest.raises(SystemExit, match="fewer than 200 photons"):
        tool.main(["--g", "0.8", "--eta", "1.44", "--photons", "200", "--top-up", "--out", out])
    for part in ("0/2", "1/2", "1/2"):                       # the last: a resume, nothing left to run
        assert tool.main(["--g", "0.8", "--eta", "1.44", "--photons", "600", "--top-up", "--part", part,
                          "--out", out]) == 0
    stem = ms.surrogate_path(0.8, 1.44, tmp_path).stem
    parts = [str(tmp_path / f"{stem}.topup600.part{k}of2.npz") for k in (0, 1)]
    assert tool.main(["--g", "0.8", "--eta", "1.44", "--photons", "600", "--out", out, "--merge", *parts]) == 0
    h, a = ms.read(ms.surrogate_path(0.8, 1.44, tmp_path))
    assert h["photons"] == 600 and a["done"].all()
    ms.Surrogate(h, a)                                      # a complete, loadable surrogate
    seeds = [run["seed"] for n in h["nodes"].values() for run in n["runs"]]
    assert len(seeds) == 2 * a["done"].size == len(set(seeds))
    i, j = 3, 5
    run = h["nodes"][f"{i}_{j}"]["runs"][-1]
    assert run["photons"] == 400 and h["nodes"][f"{i}_{j}"]["runs"][0]["photons"] == 200
    albedo, radius = ms.medium_node(ms.ONE_MINUS_ALBEDO[i], ms.TAU[j], 0.8)
    tab = mc.simulate_sphere(albedo=albedo, g=0.8, eta=1.44, optical_radius=radius, n_photons=400, seed=run["seed"],
                             n_theta=ms.N_THETA, n_u=2, n_psi=1)
    assert np.allclose(a["phi0"][i, j], (200 * base["phi0"][i, j] + 400 * tab.phi0) / 600, rtol=1e-12, atol=1e-15)
    assert np.allclose(a["phi0_se"][i, j], np.sqrt((200 * base["phi0_se"][i, j]) ** 2 + (400 * tab.phi0_se) ** 2) / 600,
                       rtol=1e-12, atol=1e-15)
