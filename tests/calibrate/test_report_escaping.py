"""Issue 14, part 4: report.html escapes every value it inserts (a stored script injection through a
sphere id in session.toml was possible in the coverage table)."""
from __future__ import annotations

import shutil
from html.parser import HTMLParser
from pathlib import Path

import pytest

HOSTILE = "<script>alert(\"x&y\")</script>'$x$<b>"


class _Text(HTMLParser):
    def __init__(self):
        super().__init__()
        self.tags, self.text = [], []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)

    def handle_data(self, data):
        self.text.append(data)


@pytest.fixture(scope="module")
def master(tmp_path_factory) -> Path:
    from tests.conftest import make_sim_session
    return make_sim_session(tmp_path_factory.mktemp("hostile") / "s", radii=(30,), width_px=96, exposures=(0.25,))


def test_hostile_sphere_id_and_name_are_escaped_everywhere(master, tmp_path, capsys):
    from app.calibrate_cli import main
    s = tmp_path / "s"
    shutil.copytree(master, s)
    toml_id = HOSTILE.replace("\\", "\\\\").replace('"', '\\"')
    text = (s / "session.toml").read_text()
    text = text.replace('id = "r30"', f'id = "{toml_id}"').replace('sphere = "r30"', f'sphere = "{toml_id}"')
    text = text.replace('name = "s"', f'name = "{toml_id} & co"').replace('material = "paraffin wax 135F"',
                                                                          f'material = "{toml_id}"')
    (s / "session.toml").write_text(text)
    assert main([str(s), "-q"]) == 0, capsys.readouterr().err
    page = (s / "calib" / "report.html").read_text()
    assert "<script" not in page.lower() and "<b><" not in page
    assert "&lt;script&gt;alert(&#34;x&amp;y&#34;)&lt;/script&gt;&#39;$x$&lt;b&gt;" in page
    parsed = _Text()
    parsed.feed(page)
    assert "script" not in parsed.tags
    text = "".join(parsed.text)
    # the id as text in: the coverage, beta and QA tables, the title and heading (name), the note (material)
    assert text.count(HOSTILE) >= 4
    assert f"Calibration report: {HOSTILE} & co" in text
