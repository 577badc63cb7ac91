"""``ucmesl report`` end to end: the folder, its figures, and report.html in headless Chromium."""

from __future__ import annotations

import re
import shutil
import subprocess

import pytest

from tests.plots.figure_checks import check_png
from tests.plots.study_files import (
    write_ablation,
    write_grown_archive,
    write_results,
    write_traced_results,
)
from ucmesl_cli.cli.main import main

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run")
IMAGE_CHECK = """<script>
window.addEventListener("load", () => {
  const all = [...document.images];
  const ok = all.filter(i => i.complete && i.naturalWidth > 0).length;
  const d = document.createElement("div");
  d.id = "image-check";
  d.textContent = "IMAGES " + ok + "/" + all.length;
  document.body.appendChild(d);
});
</script></body>"""


@pytest.fixture(scope="module")
def report_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("study")
    files = [write_results(d / "results.h5", n=5), write_ablation(d / "ablate.h5", n=5),
             write_grown_archive(d / "run0.h5", seed=0), write_grown_archive(d / "run1.h5",
                                                                             seed=1)]
    out = d / "report"
    assert main(["report", *map(str, files), "-o", str(out)]) == 0
    return out


def test_report_folder(report_dir, capsys):
    figures = sorted(p.name for p in (report_dir / "figures").iterdir())
    assert figures == ["ablation-ablate.png", "archive-run0.png", "archive-run1.png",
                       "growth.png", "results-results.png"]
    for name in figures:
        check_png(report_dir / "figures" / name, min_width=1500)
    md = (report_dir / "REPORT.md").read_text()
    assert md.count("![") == len(figures)
    assert "figures/growth.png" in md
    page = (report_dir / "report.html").read_text()
    assert page.count('src="data:image/png;base64,') == len(figures)
    assert not re.search(r'src="(?!data:)', page)  # nothing outside the file


def test_a_traced_results_file_adds_figure_1(tmp_path, capsys):
    traced = write_traced_results(tmp_path / "traced.h5")
    out = tmp_path / "report"
    assert main(["report", str(traced), "-o", str(out)]) == 0
    figures = sorted(p.name for p in (out / "figures").iterdir())
    # the file holds rule and Frontier+PID episodes: one Figure 1, of the rule selector
    assert figures == ["results-traced.png", "skill-usage-traced-rule.png"]
    check_png(out / "figures" / "skill-usage-traced-rule.png", min_width=2000)
    assert "figures/skill-usage-traced-rule.png" in (out / "REPORT.md").read_text()


def test_report_refuses_to_overwrite(report_dir, capsys):
    assert main(["report", str(report_dir / "x.h5"), "-o", str(report_dir)]) == 1
    assert "already holds a report" in capsys.readouterr().err


def _chromium(tmp_path, *args):
    profile = tmp_path / f"profile-{len(list(tmp_path.iterdir()))}"
    return subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={profile}", *args],
                          capture_output=True, text=True, timeout=120, check=False)


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (.ci/run installs it)")
def test_report_html_renders_in_headless_chromium(report_dir, tmp_path):
    page = report_dir / "report.html"
    checked = tmp_path / "checked.html"
    checked.write_text(page.read_text().replace("</body>", IMAGE_CHECK))
    dom = _chromium(tmp_path, "--virtual-time-budget=10000", "--dump-dom",
                    checked.as_uri()).stdout
    n = page.read_text().count("<img ")
    assert n == 5
    assert f"IMAGES {n}/{n}" in dom, dom[-500:]
    shot = tmp_path / "shot.png"
    _chromium(tmp_path, "--window-size=1400,2400", f"--screenshot={shot}", page.as_uri())
    rgb = check_png(shot, min_width=1400, min_height=2400)
    assert (rgb[:300] < 100).all(axis=2).mean() > 0.002  # dark text in the page's head
