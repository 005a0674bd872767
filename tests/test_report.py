"""The HTML report and the `insproc diagnose` command."""

import base64
import json
from html.parser import HTMLParser

import numpy as np
from click.testing import CliRunner

from insproc.cli import cli
from insproc.diagnostics import diagnose
from insproc.log import Log
from insproc.writers.report import write_report
from insproc.writers.run import write_run

from .synthetic import make_reference, make_run

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


class _Collect(HTMLParser):
    def __init__(self):
        super().__init__()
        self.imgs, self.tags, self.cells = [], [], []
        self._in_td = False

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        if tag == "img":
            self.imgs.append(dict(attrs))
        if tag == "td":
            self._in_td = True

    def handle_endtag(self, tag):
        if tag == "td":
            self._in_td = False

    def handle_data(self, data):
        if self._in_td:
            self.cells.append(data.strip())


def _parse(path):
    p = _Collect()
    p.feed(path.read_text(encoding="utf-8"))
    return p


def _check_images(parser, expected):
    plots = {}
    for img in parser.imgs:
        src = img["src"]
        assert src.startswith("data:image/png;base64,"), "self-contained: no external images"
        data = base64.b64decode(src.split(",", 1)[1], validate=True)
        assert data.startswith(PNG_MAGIC) and len(data) > 2000
        plots[img["data-plot"]] = data
    assert set(plots) == set(expected)


def test_report_has_every_plot(tmp_path):
    result = make_run(duration=60.0, outliers=np.array([5, 9]))
    ref = make_reference(result)
    d = diagnose(result, ref)
    path = write_report(result, d, tmp_path / "report.html", ref)
    parser = _parse(path)
    names = list(result.innovations)
    _check_images(parser, ["trajectory", "sigmas", "biases", "separation", "reference"]
                  + [f"nis-{n}" for n in names] + [f"autocorrelation-{n}" for n in names])
    assert "table" in parser.tags and "script" not in parser.tags and "link" not in parser.tags
    # the verdict table comes first and holds every check
    html_text = path.read_text()
    assert html_text.index("<table>") < html_text.index("<img")
    assert sum(c in ("PASS", "WARN", "FAIL") for c in parser.cells) == len(d["checks"])
    t_out = result.innovations["gnss_pos"].time_s[9]
    assert f"{t_out:g}" in parser.cells  # a gated outlier's time is listed


def test_report_forward_only_without_reference(tmp_path):
    result = make_run(duration=30.0)
    result.smoothed = None
    d = diagnose(result)
    path = write_report(result, d, tmp_path / "r.html")
    names = list(result.innovations)
    _check_images(_parse(path), ["trajectory", "sigmas", "biases"]
                  + [f"nis-{n}" for n in names] + [f"autocorrelation-{n}" for n in names])


def test_cli_diagnose(tmp_path):
    result = make_run(duration=40.0, s_scale=0.25)
    ref = make_reference(result)
    log_file = tmp_path / "flight.ulg"
    log_file.write_bytes(b"ULog")
    write_run(result, Log(source=str(log_file), format="ulog", reference=ref), tmp_path / "run")
    runner = CliRunner()
    r = runner.invoke(cli, ["diagnose", str(tmp_path / "run")])
    assert r.exit_code == 0, r.output
    assert "overall: FAIL" in r.output and "NIS mean" in r.output
    r = runner.invoke(cli, ["diagnose", str(tmp_path / "run"), "--json", "--html",
                            str(tmp_path / "rep.html")])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["verdict"] == "fail"
    assert d["reference"]["name"] == "EKF3"
    assert (tmp_path / "rep.html").stat().st_size > 10000
    r = runner.invoke(cli, ["diagnose", str(log_file)])
    assert r.exit_code == 2
    assert "insproc solve" in r.output and "Traceback" not in r.output
    assert len(r.output.strip().splitlines()) == 1
