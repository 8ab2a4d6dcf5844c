"""The view-falloff fit: the paper's Gaussian recovered within its standard error, the Fresnel law likewise."""
from __future__ import annotations

from dataclasses import replace

import pytest

from calibrate.pipeline import CalibrationOptions, calibrate_session
from tests.conftest import make_sim_session


@pytest.mark.parametrize("c_deg", [93.32, 60.0])
def test_gaussian_c_recovered_within_its_stderr(tmp_path, c_deg):
    folder = make_sim_session(tmp_path / "g", radii=(50, 35, 20), width_px=640, view_model="gaussian",
                              view_c_deg=c_deg, single_scatter=False)      # a separable Gaussian world
    fit = calibrate_session(folder, CalibrationOptions(view_model="gaussian")).falloff
    # measured: 92.7 +- 2.5 deg for 93.32, 60.08 +- 0.29 deg for 60 (a fitted as well: 0.007, -0.002)
    assert abs(fit.params["c_deg"] - c_deg) < 2 * fit.stderr["c_deg_stderr"]
    assert abs(fit.params["a"]) < 2 * fit.stderr["a_stderr"] + 0.01
    assert fit.stderr["c_deg_stderr"] < 0.05 * c_deg


def test_fresnel_eta_and_auto_choice(sample_calibration):
    _, result = sample_calibration
    fit = result.falloff
    assert fit.params["model"] == "fresnel"                       # the simulator's physics: auto picks it
    # measured: eta 1.437 +- 0.012 against the true 1.44
    assert abs(fit.params["eta"] - 1.44) < 3 * fit.stderr["eta_stderr"]
    alt = result.falloff_alternatives
    assert alt["gaussian"].rms_log > 1.2 * alt["fresnel"].rms_log
    assert fit.residual_by_phi and all(abs(r["mean_log"]) < 0.05 for r in fit.residual_by_phi)


def _row_errors_by_channel(folder, result, falloff: dict | None = None) -> dict[str, dict[str, float]]:
    """Per channel, each sphere's phi = 0 row error against the truth; with ``falloff``, the
    profiles re-corrected with that model dict instead of the one the calibration chose."""
    from dataclasses import replace

    from calibrate.pipeline import with_profile
    from tests.conftest import load_truth, row_errors

    if falloff is not None:
        result = replace(result, spheres=[with_profile(replace(s, warnings=()), falloff, result.options)
                                          for s in result.spheres])
    truth = load_truth(folder)
    return {ch: row_errors(truth, result, channel=ch) for ch in "RGB"}


def _mean(errors: dict[str, float]) -> float:
    return sum(errors.values()) / len(errors)


def test_per_channel_falloff_where_the_channels_differ(chromatic_session, chromatic_calibration):
    """R, G, B of a strongly chromatic wax: the per-channel fits differ by many standard errors and,
    with --per-channel-falloff, are used; every channel's rows stay within tolerance either way, and
    the shared fit (the default) is no worse."""
    from calibrate.profiles import channel_spread_sigma

    fit = chromatic_calibration.falloff
    assert fit.params["model"] == "fresnel" and len(fit.channels) == 3
    eta = [c.params["eta"] for c in fit.channels]
    se = [c.stderr["eta_stderr"] for c in fit.channels]
    # measured: eta R 1.463 +- 0.011, G 1.375 +- 0.013, B 1.333 +- 0.012: 8.1 standard errors between
    # R and B. A noise-free fit to the simulator's radiance gives R 1.434 > G 1.426 > B 1.400 (blue,
    # the least diffusive, keeps the most single scattering, which brightens grazing views): the
    # order is real, most of the spread is the fit's bias
    assert eta[0] > eta[1] > eta[2]
    assert channel_spread_sigma(fit)["eta"] > 5.0
    assert max(se) < 0.02
    assert fit.params["per_channel"] == {ch: {"eta": e} for ch, e in zip("RGB", eta)}

    per = _row_errors_by_channel(chromatic_session, chromatic_calibration)
    shared = _row_errors_by_channel(chromatic_session, chromatic_calibration,
                                    {k: v for k, v in fit.params.items() if k != "per_channel"})
    # measured mean / worst row, per channel -> shared: R 0.55 / 0.72 -> 0.56 / 0.72 %,
    # G 0.73 / 0.76 -> 0.59 / 0.73 %, B 1.12 / 1.26 -> 0.89 / 0.98 % (seeds 1-3 alike, 6.4-8.3 standard
    # errors apart): why the per-channel correction is off by default
    for ch in "RGB":
        assert max(per[ch].values()) < 0.02, (ch, per[ch])
        assert max(shared[ch].values()) < 0.015, (ch, shared[ch])
    assert sum(_mean(shared[c]) for c in "RGB") <= sum(_mean(per[c]) for c in "RGB")


def test_per_channel_falloff_is_off_by_default(chromatic_session):
    fit = calibrate_session(chromatic_session, CalibrationOptions(channels="rgb")).falloff
    assert "per_channel" not in fit.params and len(fit.channels) == 3     # fitted and reported, not used


def test_shared_falloff_where_the_channels_agree(sample_session):
    """The sample session's simulator has one falloff for all channels (Fresnel, eta 1.44): the
    per-channel fits recover it each within their errors, and the shared fit is kept."""
    from calibrate.profiles import channel_spread_sigma

    fit = calibrate_session(sample_session, CalibrationOptions(channels="rgb")).falloff
    assert "per_channel" not in fit.params and len(fit.channels) == 3
    # measured: eta R 1.431 +- 0.014, G 1.418 +- 0.012, B 1.448 +- 0.018; 1.4 standard errors apart
    for c in fit.channels:
        assert abs(c.params["eta"] - 1.44) < 3 * c.stderr["eta_stderr"]
    assert channel_spread_sigma(fit)["eta"] < 3.0


def test_gray_calibration_fits_no_channels(sample_calibration):
    _, result = sample_calibration
    assert result.falloff.channels == () and "per_channel" not in result.falloff.params


def test_correct_profile_divides_each_channel_by_its_own_falloff():
    """Known truth: P_k(theta) V_k(phi) with a Gaussian V of a different c per channel."""
    import numpy as np

    from calibrate.profiles import bin_samples, correct_profile, gaussian_falloff

    rng = np.random.default_rng(3)
    theta, phi = rng.uniform(0.0, np.pi, 400_000), rng.uniform(0.0, np.radians(80.0), 400_000)
    c_deg = (90.0, 75.0, 60.0)
    prof = lambda t: np.stack([1.2 + np.cos(t), 1.5 + np.cos(t), 2.0 + np.cos(t)], axis=-1)  # noqa: E731
    values = prof(theta) * np.stack([gaussian_falloff(phi, c_deg=c) for c in c_deg], axis=-1)
    b = bin_samples(theta, phi, values, theta_bin_deg=2.0, phi_bin_deg=2.0)
    per = {"model": "gaussian", "c_deg": 75.0, "a": 0.0,
           "per_channel": {ch: {"c_deg": c, "a": 0.0} for ch, c in zip("RGB", c_deg)}}
    true = prof(np.radians(b.theta_centres_deg))
    _, corr, se, _ = correct_profile(b, per, prefer_normal_deg=None)
    # within-bin averaging of a curved V: measured worst 0.07 % (R)
    assert np.abs(corr / true - 1).max() < 2e-3
    _, shared, _, _ = correct_profile(b, {k: v for k, v in per.items() if k != "per_channel"}, prefer_normal_deg=None)
    assert np.abs(shared[:, 0] / true[:, 0] - 1).max() > 0.05 and np.abs(shared[:, 2] / true[:, 2] - 1).max() > 0.05
    with pytest.raises(ValueError, match="per_channel"):
        correct_profile(replace(b, mean=b.mean[..., :1], stderr=b.stderr[..., :1]), per)


@pytest.mark.parametrize("etas, se, warn, used", [((1.41, 1.44, 1.45), 0.01, (), False),      # 2.8 sigma
                                                  ((1.41, 1.44, 1.45), 0.005, (), True),      # 5.7 sigma
                                                  ((1.41, 1.44, 1.45), 0.005, ("ill",), False)])
def test_per_channel_rule(etas, se, warn, used):
    from calibrate.profiles import FalloffFit, adopt_per_channel

    def fit(eta, warnings=()):
        return FalloffFit({"model": "fresnel", "eta": eta}, {"eta_stderr": se}, 0.01, warnings=warnings)
    both = replace(fit(1.43), channels=(fit(etas[0]), fit(etas[1], warn), fit(etas[2])))
    out = adopt_per_channel(both)
    assert ("per_channel" in out.params) == used
    assert out.channels == both.channels and out.params["eta"] == 1.43
    if used:
        assert out.params["per_channel"]["R"] == {"eta": 1.41}
