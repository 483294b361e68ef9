"""docs/results.md is what bench.report makes of the committed JSON, and the report cannot pass over a
file or key it needs."""

from __future__ import annotations

import difflib
import json
import shutil

import pytest

from bench import report

REGENERATE = f"run `{report.COMMAND}` and commit docs/results.md"


def test_results_doc_matches_the_committed_json():
    expected = report.render(report.RESULTS)
    current = report.OUT.read_text() if report.OUT.is_file() else ""
    if current != expected:
        diff = "".join(list(difflib.unified_diff(current.splitlines(True), expected.splitlines(True),
                                                 "docs/results.md", "as bench.report writes it"))[:60])
        pytest.fail(f"docs/results.md differs from what bench.report makes of bench/results/: {REGENERATE}\n{diff}")


def test_rendering_is_deterministic():
    assert report.render(report.RESULTS) == report.render(report.RESULTS)


def test_contents_link_every_section_by_its_github_anchor():
    text = report.OUT.read_text()
    headings = [line[3:] for line in text.splitlines() if line.startswith("## ")]
    anchors = [report.anchor(h) for h in headings]
    assert len(set(anchors)) == len(anchors), "two sections would share an anchor"
    for a in anchors:
        assert f"](#{a})" in text
    assert report.anchor("Avoidance variants: CHOMP buffer") == "avoidance-variants-chomp-buffer"


@pytest.fixture
def results_copy(tmp_path):
    folder = tmp_path / "results"
    shutil.copytree(report.RESULTS, folder, ignore=shutil.ignore_patterns("*.npz", "*.tmp"))
    return folder


def drop(folder, name: str, path: list) -> None:
    """Remove the key at `path` from results file `name` in `folder`."""
    file = folder / name
    data = json.loads(file.read_text())
    node = data
    for key in path[:-1]:
        node = node[key]
    del node[path[-1]]
    file.write_text(json.dumps(data))


@pytest.mark.parametrize("name, path", [
    ("obstacles.json", ["time_ms", "ratio_p50"]),
    ("projection.json", ["meta"]),
    ("experiments/obstacles_repeats.json", ["bend_ahead_round", "runs"]),
    ("generalization.json", ["summary", "dmp", "joint_rms_rad_common_pairs"]),
    ("grouping_paper.json", ["runs"]),
])
def test_a_missing_key_is_an_error_naming_the_file_and_the_key(results_copy, name, path):
    drop(results_copy, name, path)
    with pytest.raises(report.ReportError) as err:
        report.render(results_copy)
    message = str(err.value)
    assert f"bench/results/{name}" in message
    assert json.dumps(path[-1]) in message


def test_a_missing_file_is_an_error_naming_it(results_copy):
    (results_copy / "experiments" / "ui_frame.json").unlink()
    with pytest.raises(report.ReportError, match="ui_frame.json: missing"):
        report.render(results_copy)


def test_check_mode_fails_with_a_diff_when_the_doc_is_stale(tmp_path, capsys):
    doc = tmp_path / "results.md"
    doc.write_text(report.render(report.RESULTS).replace("**met**", "**missed**", 1))
    assert report.main(["--check", "--out", str(doc)]) == 1
    out = capsys.readouterr()
    assert "-" in out.out and "**met**" in out.out
    assert report.COMMAND in out.err
    doc.write_text(report.render(report.RESULTS))
    assert report.main(["--check", "--out", str(doc)]) == 0


def test_check_mode_reports_a_missing_key_instead_of_passing(results_copy, tmp_path, capsys):
    drop(results_copy, "service.json", ["throughput"])
    assert report.main(["--check", "--results", str(results_copy), "--out", str(report.OUT)]) == 2
    assert "service.json" in capsys.readouterr().err
