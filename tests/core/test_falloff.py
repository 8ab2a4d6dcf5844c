"""core.falloff: the view-falloff models, their file form, their one validation and their shader text."""
import math

import numpy as np
import pytest

from core.errors import UserError
from core.falloff import (MODELS, PAPER_C_DEG, FalloffError, FresnelFalloff, FresnelTiltFalloff, GaussianFalloff,
                          NoFalloff, PerChannelFalloff, describe_falloff, from_mapping)

MAPPINGS = [
    {"model": "gaussian", "c_deg": 93.32, "a": 0.0},
    {"model": "gaussian", "c_deg": 60.0, "a": 0.05},
    {"model": "fresnel", "eta": 1.44},
    {"model": "fresnel-tilt", "eta": 1.44, "b2": -0.12, "b4": 0.05},
    {"model": "none"},
    {"model": "fresnel", "eta": 1.41, "per_channel": {"R": {"eta": 1.44}, "G": {"eta": 1.38}, "B": {"eta": 1.29}}},
    {"model": "gaussian", "c_deg": 80.0, "a": 0.0,
     "per_channel": {"R": {"c_deg": 93.32, "a": 0.0}, "G": {"c_deg": 75.0, "a": 0.02}, "B": {"c_deg": 60.0, "a": 0.05}}},
    {"model": "fresnel-tilt", "eta": 1.44, "b2": -0.12, "b4": 0.05,
     "per_channel": {"R": {"eta": 1.46, "b2": -0.05, "b4": 0.02}, "G": {"eta": 1.44, "b2": -0.12, "b4": 0.05},
                     "B": {"eta": 1.35, "b2": -0.3, "b4": 0.1}}},
]


def test_paper_constant():
    assert PAPER_C_DEG == 93.32
    assert GaussianFalloff() == GaussianFalloff(c_deg=93.32, a=0.0)
    from acquire.sim.rig import SimConfig
    from core.radiance import SphereRadiance
    assert SimConfig.__dataclass_fields__["view_c_deg"].default == PAPER_C_DEG
    assert SphereRadiance.__dataclass_fields__["view_c_deg"].default == PAPER_C_DEG


@pytest.mark.parametrize("mapping", MAPPINGS, ids=lambda m: m["model"] + ("/rgb" if "per_channel" in m else ""))
def test_round_trip_is_exact(mapping):
    """to_mapping(from_mapping(m)) == m, key order included (the files stay byte-identical)."""
    f = from_mapping(mapping, "lut.json")
    back = f.to_mapping()
    assert back == mapping
    assert list(back) == list(mapping)
    if "per_channel" in mapping:
        assert isinstance(f, PerChannelFalloff) and f.per_channel
        assert [list(v) for v in back["per_channel"].values()] == [list(v) for v in mapping["per_channel"].values()]
    assert from_mapping(f, "x") is f
    hash(f)                                             # frozen: usable as a key


def test_statistics_are_dropped():
    summary = {"model": "fresnel", "eta": 1.41, "eta_stderr": 0.01, "rms_log": 0.02, "paper_c_deg": 93.32,
               "residual_by_phi": [{"phi_deg": 1.0}], "alternatives": {"gaussian": {}}, "channel_spread_sigma": {},
               "per_channel": {"R": {"eta": 1.44, "eta_stderr": 0.01}, "G": {"eta": 1.38},
                               "B": {"eta": 1.29, "rms_log": 0.03}}}
    assert from_mapping(summary, "summary.json").to_mapping() == {
        "model": "fresnel", "eta": 1.41, "per_channel": {"R": {"eta": 1.44}, "G": {"eta": 1.38}, "B": {"eta": 1.29}}}


def test_registry():
    assert tuple(MODELS) == ("gaussian", "fresnel", "fresnel-tilt", "none")
    assert [cls.PARAMETERS for cls in MODELS.values()] == [("c_deg", "a"), ("eta",), ("eta", "b2", "b4"), ()]


BAD = [
    ([1.44], "key 'view_falloff'", "expected an object with a 'model'"),
    ({"eta": 1.44}, "key 'view_falloff'", "'model'"),
    ({"model": "cosine"}, "key 'view_falloff.model'", "gaussian, fresnel, fresnel-tilt, none"),
    ({"model": "gaussian", "a": 0.0}, "key 'view_falloff.c_deg'", "missing (required by the gaussian model)"),
    ({"model": "gaussian", "c_deg": "x"}, "key 'view_falloff.c_deg'", "expected a finite number"),
    ({"model": "gaussian", "c_deg": -3.0}, "key 'view_falloff'", "view_falloff.c_deg must be > 0"),
    ({"model": "gaussian", "c_deg": 90.0, "a": True}, "key 'view_falloff.a'", "expected a finite number"),
    ({"model": "fresnel"}, "key 'view_falloff.eta'", "missing (required by the fresnel model)"),
    ({"model": "fresnel", "eta": None}, "key 'view_falloff.eta'", "expected a finite number"),
    ({"model": "fresnel", "eta": 5.0}, "key 'view_falloff'", "view_falloff.eta must be in (1, 4), got 5.0"),
    ({"model": "fresnel", "eta": 1.4, "scale": math.inf}, "key 'view_falloff.scale'", "finite number"),
    ({"model": "fresnel-tilt", "eta": 1.4, "b2": 0.1}, "key 'view_falloff.b4'", "missing"),
    ({"model": "none", "per_channel": {}}, "key 'view_falloff.per_channel'", "none model"),
    ({"model": "fresnel", "eta": 1.4, "per_channel": {"R": {"eta": 1.4}, "G": {"eta": 1.4}}},
     "key 'view_falloff.per_channel'", "must map R, G and B to parameter objects, got ['G', 'R']"),
    ({"model": "fresnel", "eta": 1.4, "per_channel": [1.4, 1.4, 1.4]}, "key 'view_falloff.per_channel'", "R, G and B"),
    ({"model": "fresnel", "eta": 1.4, "per_channel": {"R": {"eta": 1.4}, "G": 1.4, "B": {"eta": 1.4}}},
     "key 'view_falloff.per_channel.G'", "expected an object of fresnel parameters"),
    ({"model": "fresnel", "eta": 1.4, "per_channel": {"R": {"eta": 1.4, "model": "gaussian"}, "G": {"eta": 1.4},
                                                      "B": {"eta": 1.4}}},
     "key 'view_falloff.per_channel.R.model'", "one model for all channels"),
    ({"model": "fresnel", "eta": 1.4, "per_channel": {"R": {"eta": 1.4}, "G": {}, "B": {"eta": 1.4}}},
     "key 'view_falloff.per_channel.G.eta'", "missing (required by the fresnel model)"),
    ({"model": "fresnel", "eta": 1.4, "per_channel": {"R": {"eta": 0.9}, "G": {"eta": 1.4}, "B": {"eta": 1.4}}},
     "key 'view_falloff'", "view_falloff.per_channel.R.eta must be in (1, 4)"),
]


@pytest.mark.parametrize("mapping, key, what", BAD, ids=[f"{i}" for i in range(len(BAD))])
def test_one_validation_error_per_bad_key(mapping, key, what):
    with pytest.raises(FalloffError) as e:
        from_mapping(mapping, "calib/summary.json")
    assert isinstance(e.value, UserError) and isinstance(e.value, ValueError)
    assert e.value.where == "calib/summary.json"
    assert str(e.value).startswith(f"calib/summary.json: {key}"), str(e.value)
    assert what in str(e.value)


def test_missing_parameter_is_also_a_key_error():
    with pytest.raises(KeyError, match="per_channel.G.eta"):
        from_mapping({"model": "fresnel", "eta": 1.4, "per_channel": {"R": {"eta": 1.4}, "G": {}, "B": {"eta": 1.4}}},
                     "lut_meta")


PHI = np.radians(np.linspace(0.0, 90.0, 181))
TILT = np.linspace(-1.0, 1.0, 181)


def _old_fresnel_t(cos_i, eta):
    """core.dipole.fresnel_transmittance before the move, verbatim."""
    c = np.clip(np.asarray(cos_i, dtype=np.float64), 0.0, 1.0)
    sin_t2 = (1.0 - c * c) / (eta * eta)
    cos_t = np.sqrt(np.maximum(1.0 - sin_t2, 0.0))
    rs = (c - eta * cos_t) / np.maximum(c + eta * cos_t, 1e-300)
    rp = (eta * c - cos_t) / np.maximum(eta * c + cos_t, 1e-300)
    return 1.0 - 0.5 * (rs * rs + rp * rp)


def test_evaluate_is_the_old_formulas_bit_for_bit():
    np.testing.assert_array_equal(GaussianFalloff(c_deg=70.0, a=0.02).evaluate(PHI),
                                  0.02 + np.exp(-(np.degrees(PHI) / 70.0) ** 2))
    v = _old_fresnel_t(np.cos(PHI), 1.44) / _old_fresnel_t(1.0, 1.44)
    np.testing.assert_array_equal(FresnelFalloff(eta=1.44).evaluate(PHI), v)
    p2 = PHI ** 2
    np.testing.assert_array_equal(FresnelTiltFalloff(eta=1.44, b2=-0.12, b4=0.05).evaluate(PHI, TILT),
                                  v * np.exp(TILT * (-0.12 * p2 + 0.05 * p2 * p2)))
    np.testing.assert_array_equal(FresnelTiltFalloff(eta=1.44, b2=-0.12, b4=0.05).evaluate(PHI), v)
    np.testing.assert_array_equal(NoFalloff().evaluate(PHI), np.ones_like(PHI))


def test_known_values():
    assert float(GaussianFalloff(c_deg=90.0).evaluate(math.pi / 2)) == pytest.approx(math.exp(-1.0), rel=1e-15)
    assert float(GaussianFalloff(c_deg=90.0, a=0.1).evaluate(0.0)) == pytest.approx(1.1, rel=1e-15)
    assert float(FresnelFalloff(eta=1.5).evaluate(0.0)) == 1.0
    assert float(FresnelFalloff(eta=1.5).evaluate(math.pi / 2)) == pytest.approx(0.0, abs=1e-12)
    # Fresnel: flat to about 50 deg, steep near grazing (docs/METHOD.md)
    assert float(FresnelFalloff(eta=1.44).evaluate(math.radians(50.0))) > 0.98


@pytest.mark.parametrize("mapping", MAPPINGS, ids=lambda m: m["model"] + ("/rgb" if "per_channel" in m else ""))
def test_evaluate_cos_agrees_with_evaluate(mapping):
    """The shader's form (from cos phi, arccos) and the calibration's (from phi): one V."""
    f = from_mapping(mapping, "x")
    np.testing.assert_allclose(f.evaluate_cos(np.cos(PHI), TILT), f.evaluate(PHI, TILT), rtol=1e-12, atol=1e-12)
    shape = PHI.shape + ((3,) if "per_channel" in mapping else ())
    assert f.evaluate(PHI, TILT).shape == shape


def test_channels():
    per = from_mapping(MAPPINGS[5], "x")
    assert [f.eta for f in per.channels(3)] == [1.44, 1.38, 1.29]
    with pytest.raises(ValueError, match="per_channel"):
        per.channels(1)
    assert FresnelFalloff(eta=1.4).channels(2) == [FresnelFalloff(eta=1.4)] * 2


def test_describe():
    assert GaussianFalloff(c_deg=93.32, a=0.0).describe() == "c_deg=93.32, a=0"
    assert NoFalloff().describe() == ""
    assert FresnelTiltFalloff(eta=1.4, b2=0.06583, b4=-0.02932).describe() == "eta=1.4, b2=0.06583, b4=-0.02932"
    assert describe_falloff(MAPPINGS[5]) == "eta=1.41; per channel R eta=1.44, G eta=1.38, B eta=1.29"


def test_shader_text_comes_from_the_object():
    """The constants and the body of cdrf_view_falloff are the model's own, in both languages."""
    from lut.shaders import glsl_snippet, hlsl_snippet
    meta = {"width": 181, "height": 64, "u_axis": "ndotl", "kappa_min_per_mm": 0.0, "kappa_max_per_mm": 0.07}
    for mapping in MAPPINGS:
        f = from_mapping(mapping, "x")
        glsl = glsl_snippet({**meta, "view_falloff": mapping})
        hlsl = hlsl_snippet({**meta, "view_falloff": f.to_mapping()})
        for name, literal, _ in f.shader_constants():
            assert f"const float {name} = {literal};" in glsl and f"static const float {name} = {literal};" in hlsl
        for line in f.shader_body(set(), "vec3"):
            assert line in glsl
        assert ("cdrf_fresnel_t(float c)" in glsl) == f.uses_fresnel
    assert GaussianFalloff(c_deg=90.0).shader_constants()[0] == ("CDRF_FALLOFF_C_RAD", "1.57079633", "c = 90 deg")
