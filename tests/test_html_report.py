"""``relest-opt report --html`` (issue 15): one self-contained file that renders in a headless
browser with no console errors."""

import shutil
import subprocess

import pytest

from relest_opt.core.record import Record

plotly = pytest.importorskip("plotly", reason="the html extra (plotly) is not installed")
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def _records():
    runs = []
    for family in ("grid", "expander"):
        for n in (100, 1000, 10000):
            for k, label in enumerate(("cg", "sparse-direct", "sigma-eta")):
                runs.append(
                    Record(
                        solver=label,
                        family=family,
                        graph=f"{family}:{n}",
                        n=n,
                        edges=2 * n,
                        seed=0,
                        status="converged",
                        success=label != "sigma-eta" or n < 10000,
                        build_time=1e-4 * n,
                        solve_time=1e-5 * n * (k + 1),
                        residual=1e-10,
                        key=f"{family}{n}{label}",
                    )
                )
    return runs


def _render(path):
    """Chromium's DOM after the page's scripts ran, and its console lines."""
    done = subprocess.run(
        [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--enable-logging=stderr",
         "--v=0", "--virtual-time-budget=5000", "--dump-dom", path.as_uri()],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    console = [line for line in done.stderr.splitlines() if ":CONSOLE" in line]
    return done.stdout, console


def test_the_html_report_is_one_self_contained_file(tmp_path):
    from relest_opt.reports.html import write_html

    path = write_html(_records(), tmp_path / "report.html")
    text = path.read_text()
    assert "<script src=" not in text and "Plotly.newPlot" in text  # plotly inlined, no CDN
    assert text.count("<tr><td>") == 18 and "id='filter'" in text
    assert "grid: build + solve time" in text and "Performance profile" in text


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium here (.ci/run installs Debian's)")
def test_the_html_report_renders_in_chromium_with_no_console_errors(tmp_path):
    from relest_opt.reports.html import write_html

    dom, console = _render(write_html(_records(), tmp_path / "report.html"))
    assert dom.count('class="main-svg"') >= 4, "plotly drew fewer than the 4 figures"
    assert console == []
    bad = tmp_path / "bad.html"  # the check sees an error where there is one
    bad.write_text("<html><body><script>undefinedFunction();</script></body></html>")
    assert any("Uncaught ReferenceError" in line for line in _render(bad)[1])


def test_a_solver_keeps_its_colour_in_every_chart(tmp_path):
    """One colour per solver everywhere (plotly's cycle gave a solver the colour of its place
    in each chart: sigma-eta, missing at 10^4, shifted the others)."""
    import json
    import re

    from relest_opt.reports.html import write_html

    text = write_html(_records(), tmp_path / "report.html").read_text()
    colours: dict[str, set[str]] = {}
    for block in re.findall(r"Plotly\.newPlot\(\s*\"[^\"]+\",\s*(\[.*?\]),\s*\{", text, re.S):
        for trace in json.loads(block):
            colours.setdefault(trace["name"], set()).add(trace["line"]["color"])
    assert set(colours) == {"cg", "sparse-direct", "sigma-eta"}
    assert all(len(found) == 1 for found in colours.values()), colours
    assert len({next(iter(found)) for found in colours.values()}) == 3
