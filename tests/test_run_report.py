"""A finished run read back: the short line `robonet run` ends with, `report.html` (self-contained), the cost
trade-off (every candidate against its design cost, the Pareto front) in report, compare and export --pareto.

One tiny co-design run through the real command (real PPO, real archive, the best design filmed to MP4
where GL exists), shared by the tests of this file.
"""

import base64
import binascii
import contextlib
import io
import json
import os
import re
import shutil
import sqlite3
import subprocess
from html.parser import HTMLParser

import mujoco
import pytest
import yaml
from _helpers import TINY
from PIL import Image

from robonet import cli
from robonet.core import config as cfg
from robonet.envs.design import RobotDesign
from robonet.rewards import design_cost
from robonet.rundir.pareto import candidate_points, pareto_front


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """(run directory, what `robonet run` printed) of a tiny co-design run that filmed its best design."""
    root = tmp_path_factory.mktemp("report")
    recipe = root / "tiny.yaml"
    recipe.write_text(yaml.safe_dump(cfg.deep_merge(TINY, {"final": {"video_frames": 4, "quality_seeds": 1}})))
    run = root / "run"
    capture = io.StringIO()
    with contextlib.redirect_stdout(capture):
        assert cli.main(["run", str(recipe), "--out", str(run)]) == 0
    return run, capture.getvalue()


def test_run_ends_with_a_short_summary_not_its_summary_json(finished):
    run, printed = finished
    lines = printed.strip().splitlines()
    assert len(lines) < 20, printed
    summary = json.loads((run / "summary.json").read_text())
    assert f"total timesteps: {summary['total_timesteps']:,}" in printed
    assert f"#1: return {summary['best'][0]['final_return']:.1f}" in printed and "quality" in printed
    assert f"wrote {run}/" in printed and f"robonet report {run}" in printed
    assert '"design"' not in printed and "{" not in printed   # no JSON


class _Page(HTMLParser):
    """The images, videos, tables and links of a page."""

    def __init__(self):
        super().__init__()
        self.images, self.videos, self.tables, self.links, self.scripts = [], [], 0, [], 0

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.images.append(a.get("src", ""))
        elif tag == "video":
            self.videos.append(a.get("src", ""))
        elif tag == "table":
            self.tables += 1
        elif tag == "script":
            self.scripts += 1
        for key in ("href", "src"):
            if key in a:
                self.links.append(a[key])


def _decoded(uri: str, mime: str) -> bytes:
    prefix = f"data:{mime};base64,"
    assert uri.startswith(prefix), uri[:60]
    try:
        return base64.b64decode(uri[len(prefix):], validate=True)
    except binascii.Error as err:
        raise AssertionError(f"not base64: {err}") from None


def test_report_writes_a_self_contained_html_page(finished, capsys):
    run, _ = finished
    assert cli.main(["report", str(run)]) == 0
    out = capsys.readouterr().out
    page_path = run / "report.html"
    assert f"wrote {page_path} (" in out and "self-contained" in out
    assert "Pareto front of return against design cost:" in out and "Pareto front of distance" in out
    text = page_path.read_text()
    page = _Page()
    page.feed(text)
    assert all(link.startswith("data:") for link in page.links), [link[:40] for link in page.links]   # no network
    assert page.scripts == 0 and "http://" not in text and "https://" not in text
    # the curves, the pareto figure and the best designs, each a real PNG
    assert len(page.images) >= 3 + len(json.loads((run / "summary.json").read_text())["best"])
    for uri in page.images:
        with Image.open(io.BytesIO(_decoded(uri, "image/png"))) as image:
            assert image.width > 100 and image.height > 100
    if (run / "best.mp4").is_file():   # filmed (GL here): the film is in the page, the same bytes
        assert [_decoded(v, "video/mp4") for v in page.videos] == [(run / "best.mp4").read_bytes()]
    summary = json.loads((run / "summary.json").read_text())
    assert page.tables >= 4
    for key in ("candidate_timesteps", "final_training_timesteps", "quality_timesteps", "total_timesteps"):
        assert f"{summary[key]:,}" in text, key
    best = summary["best"][0]
    assert f"{best['final_return']:,.1f}" in text and f"{best['final_distance']:,.2f}" in text
    assert f"<td class=n>{design_cost(RobotDesign.from_dict(best['design'])):g}</td>" in text
    assert "plan: 2 iterations x 4 candidates, 256-640 timesteps each" in text
    assert "rule: cost_coded" in text   # the resolved config, as config.yaml holds it


def test_the_pareto_front_is_every_undominated_candidate_of_the_archive(finished):
    run, _ = finished
    points = candidate_points(run)
    with sqlite3.connect(run / "archive.sqlite") as db:
        distinct = db.execute("SELECT COUNT(DISTINCT design_hash) FROM evaluations WHERE run_id != 'seed0-final' "
                              "AND status='ok'").fetchone()[0]
    assert len(points) == distinct >= 2
    front = pareto_front(points)

    def dominated(p):
        return any(q.cost <= p.cost and q.ret >= p.ret and (q.cost < p.cost or q.ret > p.ret) for q in points)

    assert front and all(not dominated(p) for p in front)
    assert {p.key for p in points if not dominated(p)} <= {p.key for p in front} | {
        p.key for p in points if any(q.cost == p.cost and q.ret == p.ret and q.key < p.key for q in points)}
    assert [p.cost for p in front] == sorted(p.cost for p in front)
    assert all(p.cost == design_cost(p.design) for p in points)


def test_reading_the_tradeoff_adds_no_file_beside_the_archive(finished, tmp_path):
    run, _ = finished
    for name in ("archive.sqlite", "summary.json"):   # a finished run's archive, its write-ahead log closed
        shutil.copy(run / name, tmp_path / name)
    assert len(candidate_points(tmp_path)) == len(candidate_points(run))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["archive.sqlite", "summary.json"]


def test_export_pareto_writes_the_fronts_designs(finished, tmp_path, capsys):
    run, _ = finished
    front = pareto_front(candidate_points(run))
    assert cli.main(["export", str(run), "--pareto", "--out", str(tmp_path / "front")]) == 0
    printed = capsys.readouterr().out.strip().splitlines()
    assert len(printed) == len(front) and printed[0].startswith(f"pareto_1: cost {front[0].cost:g}, candidate return")
    for i, p in enumerate(front, 1):
        assert RobotDesign.from_json((tmp_path / "front" / f"pareto_{i}.json").read_text()).key == p.key
        mujoco.MjModel.from_xml_path(str(tmp_path / "front" / f"pareto_{i}.xml"))
    assert cli.main(["export", str(run), "--pareto", "--top", "2"]) == 2
    assert "not allowed with argument" in capsys.readouterr().err


def test_compare_shows_each_runs_cost_tradeoff(finished, tmp_path, capsys):
    run, _ = finished
    assert cli.main(["compare", str(run), "--plot", str(tmp_path / "cmp.png")]) == 0
    out = capsys.readouterr().out
    assert f"{run}: Pareto front of return against design cost: {len(pareto_front(candidate_points(run)))} of" in out
    with Image.open(tmp_path / "cmp_pareto.png") as image:
        assert image.width > 500


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


#: A check appended to a copy of the page: each image's decoded width, each table's rows, in the DOM.
_PROBE = """<script>
window.addEventListener("load", () => {
  const images = [...document.images].map(i => i.complete ? i.naturalWidth : -1);
  const tables = [...document.querySelectorAll("table")].map(t => t.rows.length);
  const video = document.querySelector("video");
  document.body.setAttribute("data-probe", JSON.stringify({images, tables, video: video ? video.error === null : null}));
});
</script>"""


@pytest.mark.slow
@pytest.mark.skipif(_chromium() is None, reason="no chromium binary (Debian's package chromium; .ci/run installs it)")
def test_report_renders_in_a_headless_browser(finished, tmp_path):
    run, _ = finished
    if not (run / "report.html").is_file():
        assert cli.main(["report", str(run)]) == 0
    probe = tmp_path / "probe.html"
    probe.write_text((run / "report.html").read_text().replace("</body>", _PROBE + "</body>"))
    done = subprocess.run([_chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                           "--no-first-run", "--disable-background-networking", "--disable-component-update",
                           "--disable-sync", f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=10000",
                           "--dump-dom", probe.as_uri()], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "HOME": str(tmp_path)})
    assert done.returncode == 0, done.stderr[-2000:]
    found = re.search(r'data-probe="([^"]*)"', done.stdout)
    assert found, done.stdout[-2000:]
    result = json.loads(found.group(1).replace("&quot;", '"'))
    assert result["images"] and all(w > 100 for w in result["images"]), result   # every image decoded
    assert len(result["tables"]) >= 4 and all(rows >= 2 for rows in result["tables"]), result
    assert result["video"] in (None, True), result   # the film decoded (or the run had none)
