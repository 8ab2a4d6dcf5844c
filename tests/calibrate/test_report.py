"""``calib/report.html``: self-contained, every section and figure there, and the edge cases
(a sphere with no warnings, a one-sphere session, an RGB calibration)."""
from __future__ import annotations

import base64
import re
import time
from dataclasses import replace
from html.parser import HTMLParser

import numpy as np
import pytest

from calibrate.report import PAPER_TABLE1, render_figures, write_report
from app.calibrate_job import build_products

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
SECTIONS = ("spheres", "profiles", "falloff", "lut", "trust", "beta", "qa", "settings")


class _Page(HTMLParser):
    """Collects every tag's attributes, the text, and the rows of each table."""

    def __init__(self):
        super().__init__()
        self.tags: list[tuple[str, dict]] = []
        self.text: list[str] = []
        self.tables: list[list[list[str]]] = []
        self._row: list[str] | None = None
        self._cell: list[str] | None = None

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))
        if tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self._row = []
        elif tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._row is not None and self._cell is not None:
            self._row.append("".join(self._cell).strip())
            self._cell = None
        elif tag == "tr" and self._row is not None and self.tables:
            self.tables[-1].append(self._row)
            self._row = None

    def handle_data(self, data):
        self.text.append(data)
        if self._cell is not None:
            self._cell.append(data)


def _parse(path) -> _Page:
    page = _Page()
    page.feed(path.read_text(encoding="utf-8"))
    return page


def _png_size(data: bytes) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR chunk, after checking the signature."""
    assert data[:8] == PNG_MAGIC and data[12:16] == b"IHDR"
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def _assert_self_contained(page: _Page) -> list[bytes]:
    """No scripts, no style sheets or frames from elsewhere, every src a PNG data URI; returns the PNGs."""
    pngs = []
    for tag, attrs in page.tags:
        assert tag not in ("script", "link", "iframe", "object", "embed"), tag
        if "href" in attrs:
            assert attrs["href"].startswith("#"), attrs["href"]          # in-page anchors only
        if "src" in attrs:
            assert tag == "img", tag
            m = re.fullmatch(r"data:image/png;base64,([A-Za-z0-9+/=]+)", attrs["src"])
            assert m, attrs["src"][:60]
            data = base64.b64decode(m.group(1), validate=True)
            w, h = _png_size(data)
            assert 100 <= w <= 2000 and 100 <= h <= 1400, (w, h)
            pngs.append(data)
    return pngs


def _sphere_imgs(page: _Page) -> list[str]:
    return [a["alt"] for t, a in page.tags if t == "img" and a.get("class") == "sphere"]


def _beta_table(page: _Page) -> list[list[str]]:
    return next(t for t in page.tables if t and t[0][:1] == ["sphere"] and "paper β (°)" in t[0])


@pytest.fixture(scope="module")
def sample(sample_calibration):
    _, result = sample_calibration
    return result, build_products(result).built


def test_report_is_self_contained_and_complete(sample, tmp_path):
    result, built = sample
    # one sphere flagged, the others clean; one session-level warning
    flagged = replace(result.spheres[2], warnings=["r40_cross_ev0.dng: 1.3% of sphere pixels clipped in every "
                                                   "exposure (limit 0.5%); they are left out"])
    spheres = [flagged if i == 2 else s for i, s in enumerate(result.spheres)]
    session_warning = "view-falloff fit is ill-conditioned (condition number 3.4e+12): phi covers too little"
    result = replace(result, spheres=spheres, warnings=[session_warning, *flagged.warnings])

    t0 = time.perf_counter()
    path = write_report(result, built, tmp_path / "calib" / "report.html")
    elapsed = time.perf_counter() - t0
    assert path == tmp_path / "calib" / "report.html" and path.is_file()
    assert [p.name for p in path.parent.iterdir()] == ["report.html"]       # no temporary left behind
    assert elapsed < 10.0                 # ~2 s on a laptop; generous for loaded CI machines

    page = _parse(path)
    text = " ".join(page.text)
    ids = {a.get("id") for _, a in page.tags}
    assert set(SECTIONS) <= ids
    pngs = _assert_self_contained(page)
    assert len(pngs) == len(result.spheres) + 7     # spheres, 2 profile figures, falloff, coverage, LUT, trust, beta
    assert sorted(_sphere_imgs(page)) == sorted(f"sphere {s.spec.id}" for s in result.spheres)

    # the beta table: every sphere, both betas, and the paper's Table 1 beside the paper's radii
    rows = {r[0]: r for r in _beta_table(page)[1:]}
    header = _beta_table(page)[0]
    assert set(rows) == {s.spec.id for s in result.spheres}
    for s in result.spheres:
        r = rows[s.spec.id]
        assert float(r[header.index("β fitted d (°)")]) == pytest.approx(np.degrees(s.fit.beta_rad), abs=0.006)
        assert float(r[header.index("β apparent (°)")]) == pytest.approx(np.degrees(s.beta_apparent_rad), abs=0.006)
        assert float(r[header.index("paper β (°)")]) == PAPER_TABLE1[s.spec.radius_mm][1]

    # warnings: the flagged sphere's with its numbers, the session's, and "no warnings" for the clean ones
    assert "1.3% of sphere pixels clipped" in text and "(limit 0.5%)" in text
    assert "condition number 3.4e+12" in text
    assert "2 warnings" in text
    card_html = dict(re.findall(r'<div class="card" id="sphere-([^"]+)">(.*?)</div></div>', path.read_text(),
                                flags=re.S))
    assert len(card_html) == len(result.spheres)
    assert "clipped" in card_html[flagged.spec.id]
    assert all("no warnings" in card_html[s.spec.id] for s in result.spheres if s is not flagged)

    # settings: every option, both view models with their residuals, the chosen one marked
    for k, v in vars(result.options).items():
        assert k in text
    chosen = result.falloff.params["model"]
    assert f"{chosen} ✓ chosen" in text
    for name, fit in result.falloff_alternatives.items():
        assert name in text and f"{fit.rms_log:.4f}" in text
    assert "93.32" in text


def test_one_sphere_session_rgb_and_no_warnings(sample_calibration, sample, tmp_path):
    """A one-sphere result and an RGB calibration (3 channels) both render; a clean run says so."""
    from calibrate.pipeline import CalibrationOptions, calibrate_session
    folder, result = sample_calibration
    one = replace(result, spheres=[result.spheres[-1]], warnings=[])
    built_one = build_products(one).built
    page = _parse(write_report(one, built_one, tmp_path / "one.html"))
    assert len(_assert_self_contained(page)) == 8
    assert _sphere_imgs(page) == [f"sphere {one.spheres[0].spec.id}"]
    assert [r[0] for r in _beta_table(page)[1:]] == [one.spheres[0].spec.id]
    assert "no warnings" in " ".join(page.text)

    rgb = calibrate_session(folder, CalibrationOptions(channels="rgb"))
    assert rgb.channel_names == ("R", "G", "B")
    page = _parse(write_report(rgb, build_products(rgb).built, tmp_path / "rgb.html"))
    assert len(_assert_self_contained(page)) == len(rgb.spheres) + 7
    assert "channels rgb" in " ".join(" ".join(page.text).split())
    # one falloff for all channels in this simulator: fitted per channel, shown, not used (the default)
    assert "not used (the default; --per-channel-falloff uses them beyond 3 standard errors)" in \
        " ".join(" ".join(page.text).split())


def test_figures_are_small_and_decodable(sample):
    result, built = sample
    figs = render_figures(result, built, dpi=60)
    assert {f"sphere_{s.spec.id}" for s in result.spheres} <= set(figs)
    for name, data in figs.items():
        w, h = _png_size(data)
        assert w * h < 1_000_000, name                      # small figures: the report stays light


def test_write_report_leaves_an_old_report_when_it_fails(sample, tmp_path):
    result, built = sample
    path = tmp_path / "report.html"
    path.write_text("old")
    broken = replace(result, spheres=[replace(result.spheres[0], fit=None)])
    with pytest.raises(AttributeError):
        write_report(broken, built, path)
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["report.html"]


def test_per_channel_falloff_is_reported(chromatic_calibration, sample_calibration, tmp_path):
    """Where the view falloff went per channel, the report shows R, G and B with their errors and
    residuals (where it did not, the same table says so: test_one_sphere_session_rgb_and_no_warnings);
    a gray calibration has none."""
    result = chromatic_calibration
    page = _parse(write_report(result, build_products(result).built, tmp_path / "rgb.html"))
    assert len(_assert_self_contained(page)) == len(result.spheres) + 7
    text = " ".join(" ".join(page.text).split())
    assert "fresnel (eta = " in text and ") per channel, rms log" in text
    from calibrate.profiles import channel_spread_sigma
    worst = max(channel_spread_sigma(result.falloff).values())        # 8.1 here
    assert f"used : the channels differ by up to {worst:.1f} standard errors" in text
    table = next(t for t in page.tables if t and t[0][:1] == ["channel"])
    assert [r[0] for r in table[1:]] == ["R, G, B averaged", "R", "G", "B"]
    for r, fit in zip(table[2:], result.falloff.channels):
        assert r[1] == f"eta = {fit.params['eta']:.3f} ± {fit.stderr['eta_stderr']:.3f}"
        assert float(r[2]) == pytest.approx(fit.rms_log, abs=1e-4)
    views = next(t for t in page.tables if t and t[0][:1] == ["view model"])
    assert any(r[0] == "fresnel ✓ chosen" for r in views)

    _, gray = sample_calibration
    page = _parse(write_report(gray, build_products(gray).built, tmp_path / "gray.html"))
    assert not any(t and t[0][:1] == ["channel"] for t in page.tables)
