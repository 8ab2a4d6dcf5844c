"""report.html's "How far the LUT can be trusted" (issue 13 item 6): the budget shown is the build's,
the shares are recovered from terms of known size, the advice follows the inputs, and every value
inserted stays escaped."""
from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest

from calibrate.report import (MC_MEDIAN_SIGMA_ONE_LIGHT, MC_WITHIN_2SIGMA_ONE_LIGHT, MC_WITHIN_2SIGMA_SWEEP,
                              SWEEP_COMMAND, TILE_COMMAND,
                              render_report, trust_budget, trust_section)
from app.calibrate_job import build_products
from tests.calibrate.test_report import _Page

HOSTILE = "<script>alert(\"x&y\")</script>'$x$<b>"
CLASS_WORDS = {"measured": "measured", "view_model": "seen only obliquely (on the view model)",
               "filled": "filled", "extrapolated": "extrapolated"}


class _Section(_Page):
    """The report page's parser (tables of cell text, tags with their attributes, all text), with
    the section's words and advice."""

    @property
    def words(self) -> str:
        return " ".join("".join(self.text).split())

    def advice(self) -> set[str]:
        return {a["data-advice"] for _, a in self.tags if "data-advice" in a}


def _parse(html: str) -> _Section:
    p = _Section()
    p.feed(html)
    return p


def _pct_value(cell: str) -> float:
    """``'0.381 %'`` -> 0.00381."""
    m = re.fullmatch(r"([0-9.eE+-]+) %", cell)
    assert m, cell
    return float(m.group(1)) / 100.0


@pytest.fixture(scope="module")
def sample(sample_calibration):
    _, result = sample_calibration
    return result, build_products(result).built


def _section(result, built) -> _Section:
    return _parse(trust_section(result, built, {"trust": b""}))


def test_the_section_shows_the_builds_budget(sample):
    """Every figure of built.report["uncertainty"] parsed back from the page (3 significant digits:
    within 0.5 % of the value), the cell counts exactly, the figure and the nav link there."""
    result, built = sample
    page = render_report(result, built, dpi=40)
    assert '<a href="#trust">' in page
    sec_html = page[page.index('<h2 id="trust">'):page.index('<h2 id="beta">')]
    assert sec_html.count('<img class="fig"') == 1 and "data:image/png;base64," in sec_html
    sec = _parse(sec_html)
    budget, flat = sec.tables[0], sec.tables[1]
    header, rows = budget[0], {r[0]: r for r in budget[1:]}
    unc = built.report["uncertainty"]
    assert set(unc["terms"]) == set(built.sigma_terms) | {"total"} == set(rows) - {"cells"}
    for name, st in unc["terms"].items():
        for col, key in ((2, "median_rel"), (3, "p90_rel")):
            assert _pct_value(rows[name][col]) == pytest.approx(st[key], rel=5e-3, abs=1e-12), (name, key)
    for key, st in unc["by_mask"].items():
        col = header.index(f"median: {CLASS_WORDS[key]}")
        assert _pct_value(rows["total"][col]) == pytest.approx(st["median_rel"], rel=5e-3), key
        assert int(rows["cells"][col]) == st["cells"], key
    assert int(rows["cells"][2]) == unc["strong_cells"]
    fl = built.report["flat_limit"]
    fr = {r[0]: r[1] for r in flat[1:]}
    assert fr["how κ = 0 was set"] == fl["method"] == "trend"
    assert fr["checked against"] == fl["checked_against"]
    assert _pct_value(fr["relative uncertainty of the flat row"]) == pytest.approx(fl["sigma_rel"][0], rel=5e-3)
    for n, a in fl["alternatives_rel"].items():
        assert f"{n}: {a[0]:.4f}" in fr["the estimates, relative to the one used"]
    words = sec.words
    tot = unc["terms"]["total"]
    assert f"is {100 * tot['median_rel']:.3g} % at the median; 90 % of them are within {100 * tot['p90_rel']:.3g} %" \
        in words


def test_per_class_figures_come_from_the_builds_terms(sample):
    """trust_budget's strong cells are the build's: its total per mask class, the root sum of squares
    of the stored terms, reproduces the build's by_mask medians (terms stored as float32)."""
    _, built = sample
    b = trust_budget(built)
    mask = np.asarray(built.mask)
    codes = {"measured": 0, "filled": 1, "extrapolated": 2, "view_model": 3}
    assert int(b["strong"].sum()) == built.report["uncertainty"]["strong_cells"]
    for key, st in built.report["uncertainty"]["by_mask"].items():
        sel = b["strong"] & (mask == codes[key])
        assert b["classes"][key]["cells"] == st["cells"]
        assert float(np.median(b["total_rel"][sel])) == pytest.approx(st["median_rel"], rel=1e-5)
        assert sum(b["classes"][key]["share"].values()) == pytest.approx(1.0, abs=1e-12)


def test_shares_recovered_from_terms_of_known_size(sample):
    """Terms set to 3 % and 4 % of the value everywhere (the rest zero): each class's shares of the
    variance are 9/25 and 16/25, the medians 3 % and 4 %, to float32 rounding."""
    _, built = sample
    v = np.asarray(built.lut.values, dtype=np.float64)
    terms = {n: np.zeros_like(t) for n, t in built.sigma_terms.items()}
    terms["pixel"] = (0.03 * v).astype(np.float32)
    terms["interpolation"] = (0.04 * v).astype(np.float32)
    b = trust_budget(replace(built, sigma_terms=terms))
    assert b["classes"]
    for c in b["classes"].values():
        assert c["share"]["pixel"] == pytest.approx(9 / 25, abs=1e-5)
        assert c["share"]["interpolation"] == pytest.approx(16 / 25, abs=1e-5)
        assert c["share"]["flat_limit"] == c["share"]["view_model_and_fill"] == 0.0
        assert c["median_rel"]["pixel"] == pytest.approx(0.03, rel=1e-5)
    assert np.nanmedian(b["total_rel"][b["strong"]]) == pytest.approx(0.05, rel=1e-5)


def test_one_light_session_is_told_to_sweep_and_what_the_budget_leaves_out(sample):
    result, built = sample
    assert all(s.light_directions == 1 for s in result.spheres)
    sec = _section(result, built)
    assert "sweep" in sec.advice() and SWEEP_COMMAND in sec.words
    vm = built.report["uncertainty"]["by_mask"]["view_model"]["cells"]
    n = built.report["uncertainty"]["strong_cells"]
    assert f"so {100 * vm / n:.0f} % of the strong cells ({vm} cells) rest on the view model" in sec.words
    assert "σ carries it as a prior, not as a measurement" in sec.words
    assert (f"within 2 σ in at least {100 * MC_WITHIN_2SIGMA_ONE_LIGHT:.0f} % of the strong cells with one light "
            f"(the aim is 90 %), at a median σ of up to {100 * MC_MEDIAN_SIGMA_ONE_LIGHT:.1f} %; with a 5-angle "
            f"sweep in at least {100 * MC_WITHIN_2SIGMA_SWEEP:.0f} %") in sec.words
    # the sample's flat limit comes from the trend: a tile is recommended, with the flat row's uncertainty
    assert "tile" in sec.advice() and TILE_COMMAND in sec.words
    assert f"(± {100 * built.report['flat_limit']['sigma_rel'][0]:.3g} %)" in sec.words


def test_swept_session_is_not_told_to_sweep(sample):
    result, built = sample
    swept = replace(result, spheres=[replace(s, light_directions=5) for s in result.spheres])
    sec = _section(swept, built)
    assert "sweep" not in sec.advice() and SWEEP_COMMAND not in sec.words
    assert "This session has a light-angle sweep" in sec.words and "σ rests on what the data show" in sec.words


def test_measured_flat_limit_is_not_told_to_add_a_tile_and_energy_is(sample):
    result, built = sample
    measured = replace(built, report={**built.report, "flat_limit": {
        "method": "measured", "checked_against": None, "sigma_rel": [0.0], "alternatives_rel": {}}})
    sec = _section(result, measured)
    assert "tile" not in sec.advice() and TILE_COMMAND not in sec.words
    assert {r[0]: r[1] for r in sec.tables[1][1:]}["how κ = 0 was set"] == "measured"
    assert "The flat limit κ = 0 was measured on a flat tile" in sec.words
    assert "measured on a flat tile" not in _section(result, built).words
    energy = replace(built, report={**built.report, "flat_limit": {
        "method": "energy", "checked_against": "trend", "sigma_rel": [0.0985], "alternatives_rel": {}}})
    sec = _section(result, energy)
    assert "tile" in sec.advice() and "from the flattest sphere's total brightness" in sec.words
    assert "(± 9.85 %)" in sec.words


def test_pixel_noise_dominating_asks_for_longer_exposures(sample):
    """The sample's largest term is not the pixel noise: no exposure advice. Pixel terms 10 times the
    others: the advice names the session's exposures and a bracket up from its longest."""
    result, built = sample
    assert "exposure" not in _section(result, built).advice()
    terms = dict(built.sigma_terms)
    terms["pixel"] = terms["pixel"] * 1e3
    sec = _section(result, replace(built, sigma_terms=terms))
    assert "exposure" in sec.advice()
    exps = sorted({s.exposure_s for s in result.session.shots if s.kind == "light" and s.exposure_s})
    assert f"now {', '.join(f'{e:g}' for e in exps)} s" in sec.words
    assert f"acquire plan --exposures {exps[-1]:g} {4 * exps[-1]:g} {16 * exps[-1]:g}" in sec.words


def test_hostile_text_stays_escaped(sample):
    """A hostile sphere id (named where extrapolated cells dominate) and hostile flat-limit names are
    inserted as text: no tag comes of them."""
    result, built = sample
    small = min(result.spheres, key=lambda s: s.spec.radius_mm)
    spheres = [replace(s, spec=replace(s.spec, id=HOSTILE)) if s is small else s for s in result.spheres]
    mask = np.asarray(built.mask)
    terms = {n: np.where((mask == 2)[..., None], t * 1e3, t).astype(np.float32) for n, t in built.sigma_terms.items()}
    hostile = replace(built, sigma_terms=terms, report={**built.report, "flat_limit": {
        "method": HOSTILE, "checked_against": HOSTILE, "sigma_rel": [0.01], "alternatives_rel": {HOSTILE: [1.0]}}})
    html = trust_section(replace(result, spheres=spheres), hostile, {"trust": b""})
    assert "<script" not in html.lower() and "<b><" not in html
    sec = _parse(html)
    assert "script" not in {t for t, _ in sec.tags}
    assert "smaller" in sec.advice()
    text = "".join(sec.text)
    assert text.count(HOSTILE) >= 4          # the advice (sphere, flat method), the flat table (method, check, name)


def test_a_build_without_a_budget_says_so(sample):
    result, built = sample
    bare = replace(built, sigma_terms={})
    assert trust_budget(bare) is None
    sec = _section(result, bare)
    assert "This LUT build carries no uncertainty budget." in sec.words and not sec.tables
