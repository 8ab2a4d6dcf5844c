"""The flat anchor (kappa = 0): with the fitted refractive index it carries the entry Fresnel factor."""
from __future__ import annotations

import numpy as np

from core.dipole import exitance_profile, flat_exitance
from core.radiance import Medium
from lut.build import ProfileRow, anchor_eta_from, lut_function


def _rows():
    m = Medium.from_lengths()
    rows = []
    for r in (50, 45, 40, 35, 30, 25, 20, 15):
        t, p = exitance_profile(float(r), m)
        th = np.degrees(t)
        g = p.mean(axis=1, keepdims=True)
        rows.append(ProfileRow(1.0 / r, th, g, 1e-3 * g, np.ones(th.size, bool), (0.0, 180.0)))
    return rows, m


def test_fresnel_anchor_matches_the_flat_limit():
    rows, m = _rows()
    theta = np.linspace(0.5, 89.5, 90)
    flat = flat_exitance(np.radians(theta), m).mean(axis=1)
    flat = flat / flat[0]
    plain = lut_function(rows).raw(theta, [0.0])[0, :, 0]
    fres = lut_function(rows, anchor_eta=1.44).raw(theta, [0.0])[0, :, 0]
    # measured: max(cos) misses the flat slab's shape by up to 0.062 (16 8-bit steps); with T(theta), 3e-16
    err_plain = np.max(np.abs(plain / plain[0] - flat))
    err_fres = np.max(np.abs(fres / fres[0] - flat))
    assert err_plain > 0.03 and err_fres < 1e-6
    assert abs(fres[0] - 1.0) < 1e-4            # the scale docs/FORMATS.md fixes: kappa = 0, theta = 0 is 1


def test_anchor_eta_from_view_models():
    assert anchor_eta_from({"model": "fresnel", "eta": 1.4}) == 1.4
    assert anchor_eta_from({"model": "fresnel-tilt", "eta": 1.5, "b2": 0, "b4": 0}) == 1.5
    assert anchor_eta_from({"model": "gaussian", "c_deg": 93.3, "a": 0}) is None
    assert anchor_eta_from(None) is None
