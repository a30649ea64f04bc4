"""Reports: the helpers, the README assembly, and ``impc report --quick`` end to end."""

from __future__ import annotations

import base64
import json
import re

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import nbformat
import numpy as np
import pandas as pd
import papermill as pm
import pytest
from typer.testing import CliRunner

from impc_framework.bench.speed import RECORD_COMMAND
from impc_framework.cli import app
from impc_framework.errors import SpecError
from impc_framework.reporting import report
from impc_framework.reporting.report import (
    STUDIES,
    StudyRun,
    expected_files,
    markdown_table,
    run_report,
    save_figure,
    save_note,
    save_table,
    studies_dir,
    write_html,
    write_readme,
)
from impc_framework.reporting.study import SPEC_REPORT


def test_save_figure_writes_png_and_svg(tmp_path):
    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    png, svg = save_figure(fig, tmp_path, "line")
    plt.close(fig)
    assert png.read_bytes().startswith(b"\x89PNG")
    assert "<svg" in svg.read_text()


def test_save_figure_refuses_a_patch_outside_its_axes(tmp_path):
    from matplotlib import patches
    from matplotlib.transforms import Bbox, TransformedBbox

    fig, (main, zoom) = plt.subplots(1, 2)
    for ax in (main, zoom):
        disc = patches.Circle((0, 0), 1.0)
        ax.add_patch(disc)
        # Fig. 2(a)'s zoom before: clipped to the full view's box only, not to its own axes.
        disc.set_clip_box(TransformedBbox(Bbox.from_extents(-2, -2, 2, 2), ax.transData))
        ax.set_xlim(-2, 2)
        ax.set_ylim(-2, 2)
    save_figure(fig, tmp_path, "whole")
    zoom.set_xlim(0.5, 1.5)
    zoom.set_ylim(-0.5, 0.5)
    zoom.patches[0].set_clip_path(None)
    with pytest.raises(ValueError, match="figure spilled: Circle"):
        save_figure(fig, tmp_path, "spilled")
    assert not (tmp_path / "figures" / "spilled.png").exists()
    zoom.patches[0].set_clip_path(zoom.patch)  # what draw_closed_loops keeps now
    save_figure(fig, tmp_path, "clipped")
    plt.close(fig)


def test_save_table_round_trips_csv_and_writes_markdown(tmp_path):
    df = pd.DataFrame({"N": [4, 24], "mean_s": [0.1, np.nan], "label": ["a|b", "c"]})
    csv, md = save_table(df, tmp_path, "t")
    pd.testing.assert_frame_equal(pd.read_csv(csv), df)
    lines = md.read_text().splitlines()
    assert lines[0] == "| N | mean_s | label |"
    assert lines[1] == "| --- | --- | --- |"
    assert lines[2] == "| 4 | 0.1 | a\\|b |"  # a pipe in a cell must not split the column
    assert lines[3] == "| 24 | – | c |"


def test_markdown_table_with_index():
    df = pd.DataFrame({"x": [1.23456789]}, index=pd.Index(["r"], name="row"))
    assert markdown_table(df, index=True).splitlines()[2] == "| r | 1.235 |"


def test_every_study_has_a_notebook_with_a_parameters_cell_and_no_outputs():
    folder = studies_dir()
    studies = [*STUDIES, *SPEC_REPORT.studies]
    assert sorted(p.stem for p in folder.glob("*.ipynb")) == sorted(s.name for s in studies)
    for study in studies:
        nb = nbformat.read(folder / f"{study.name}.ipynb", as_version=4)
        nbformat.validate(nb)
        tagged = [c for c in nb.cells if "parameters" in c.metadata.get("tags", [])]
        assert len(tagged) == 1, study.name
        assert {"out_dir", "quick", "seed"} <= set(study.parameters), study.name
        for name in study.parameters:
            assert f"{name} =" in tagged[0].source, (study.name, name)
        code = [c for c in nb.cells if c.cell_type == "code"]
        assert all(not c.outputs and c.execution_count is None for c in code), study.name
        text = "\n".join(c.source for c in code)
        assert "sys.path" not in text, study.name
        for name in study.figures:
            assert f'"{name}"' in text, (study.name, name)
        for name in study.tables:
            assert f'"{name}"' in text, (study.name, name)


def _readme(tmp_path, study, note):
    fig, _ = plt.subplots()
    for name in study.figures:
        save_figure(fig, tmp_path, name)
    plt.close(fig)
    for name in study.tables:
        save_table(pd.DataFrame({"a": range(30)}), tmp_path, name)
    save_note(tmp_path, study.name, note)
    return write_readme(
        tmp_path,
        [StudyRun(study.name, "ok", 1.0)],
        studies=[study],
        quick=True,
        seed=7,
        store=tmp_path / "s.sqlite",
        command="impc report --quick",
    ).read_text()


def test_readme_links_long_tables_to_their_note_and_stays_under_20_kb(tmp_path):
    """From the committed report's notes and tables (the full run's): the README the
    generator writes is at most 20 KB, a table longer than the inline limit only linked."""
    import shutil

    from tests.docsite import ROOT

    committed = ROOT / "reports"
    for folder in ("notes", "tables"):
        shutil.copytree(committed / folder, tmp_path / folder)
    (tmp_path / "figures").mkdir()
    for study in STUDIES:
        for name in study.figures:
            (tmp_path / "figures" / f"{name}.png").write_bytes(b"png")
    readme = write_readme(
        tmp_path,
        [StudyRun(s.name, "ok", 1.0) for s in STUDIES],
        studies=STUDIES,
        quick=False,
        seed=0,
        store=tmp_path / "bench.sqlite",
        command="impc report --out reports",
    ).read_text()
    assert len(readme.encode()) <= 20_000
    blocks = re.findall(r"(?:^\|.*\n)+", readme, re.M)
    assert blocks and max(len(b.splitlines()) - 2 for b in blocks) <= report._INLINE_ROWS
    assert "see [notes/tables_benchmark.md](notes/tables_benchmark.md)" in readme


def test_readme_shows_figures_links_tables_and_collects_findings(tmp_path):
    study = STUDIES[2]
    readme = _readme(tmp_path, study, "Ours: 3 steps.\n\nFinding: ours takes 52\nat t = 0.")
    for name in study.figures:
        assert f"![{name}](figures/{name}.png)" in readme
    for name in study.tables:
        # Long tables are linked as CSV with their length, never pasted in.
        assert f"[{name}.csv](tables/{name}.csv) (30 rows)" in readme
    assert "| 29 |" not in readme
    findings = readme.index("## Findings")
    assert readme.index("- **Fig. 4**: ours takes 52 at t = 0.") > findings
    section = readme[readme.index(f"## {study.title}") :]
    assert "Ours: 3 steps." in section and "Finding:" not in section
    assert "seed 7" in readme
    provenance = json.loads((tmp_path / "provenance.json").read_text())
    assert provenance["seed"] == 7 and provenance["versions"]["python"]


def _assert_self_contained(page: str, figures) -> None:
    sources = re.findall(r'<img[^>]*src="([^"]+)"', page)
    assert len(sources) == len(figures)
    for src in sources:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1]).startswith(b"\x89PNG")
    assert not re.search(r"<(script|iframe)\b", page)
    # A link may only carry its resource inline (the empty icon that stops a favicon request).
    links = re.findall(r"<link\b[^>]*>", page)
    assert all(re.search(r'href="data:', link) for link in links), links
    assert not re.search(r'(src|href)="https?://', page)


def test_html_report_is_one_self_contained_page(tmp_path):
    study = STUDIES[0]
    _readme(tmp_path, study, "Finding: a <b>bold</b> claim.\n\n| a | b |\n| --- | --- |\n| 1 | 2 |")
    page = write_html(tmp_path).read_text()
    assert page.startswith("<!DOCTYPE html>") and "<table>" in page
    assert "&lt;b&gt;" in page  # raw HTML in a note is shown, not injected
    _assert_self_contained(page, study.figures)
    assert not list(tmp_path.rglob(".*.png")) and not list(tmp_path.rglob(".*.md"))


def test_full_report_without_a_store_names_the_field(tmp_path):
    with pytest.raises(SpecError, match="store"):
        run_report(tmp_path, quick=False)


def test_unknown_study_is_rejected(tmp_path):
    with pytest.raises(SpecError, match="study"):
        run_report(tmp_path, quick=True, only=["fig9"])


def test_cli_report_without_store_exits_2(tmp_path):
    result = CliRunner().invoke(app, ["report", "--out", str(tmp_path)])
    assert result.exit_code == 2
    assert "store" in result.output


def test_a_full_run_of_studies_that_read_no_store_needs_no_store(tmp_path, monkeypatch):
    import impc_framework.reporting.report as report

    ran = []
    monkeypatch.setattr(pm, "execute_notebook", lambda *a, **kw: ran.append(kw["parameters"]))
    result = report.run_report(tmp_path, only=["speed_benchmark"], log=lambda _: None)
    # Only the parameters the study declares; the (missing) store is not asked for.
    assert ran == [{"out_dir": str(tmp_path.resolve()), "quick": False, "seed": 0}]
    assert result.runs[0].missing and not (tmp_path / "bench.sqlite").exists()


@pytest.mark.slow
def test_speed_study_without_its_record_names_the_path_and_the_command(tmp_path):
    missing = tmp_path / "speed.json"
    with pytest.raises(pm.PapermillExecutionError) as err:
        pm.execute_notebook(
            studies_dir() / "speed_benchmark.ipynb",
            tmp_path / "out.ipynb",
            parameters={"out_dir": str(tmp_path), "record": str(missing)},
            kernel_name="python3",
            progress_bar=False,
        )
    assert err.value.ename == "StoreError"  # a missing record is a stored result, not a spec
    assert str(missing) in err.value.evalue and RECORD_COMMAND in err.value.evalue


@pytest.mark.slow
def test_quick_speed_study_runs_the_benchmark_and_writes_its_files(tmp_path):
    result = run_report(tmp_path, quick=True, only=["speed_benchmark"], log=lambda _: None)
    assert result.ok, result.runs
    study = next(s for s in STUDIES if s.name == "speed_benchmark")
    assert all(p.is_file() and p.stat().st_size for p in expected_files(tmp_path, [study]))
    assert json.loads((tmp_path / "speed-quick.json").read_text())["horizons"]
    # The quick store is swept only for the studies that read it.
    assert not (tmp_path / "bench-quick.sqlite").exists()
    note = (tmp_path / "notes" / "speed_benchmark.md").read_text()
    assert note.count("Finding:") == 2 and RECORD_COMMAND in note
    readme = (tmp_path / "README.md").read_text()
    assert "- **Speed**: at N = 24 the default iMPC" in readme


@pytest.mark.slow
def test_quick_report_executes_every_notebook_and_writes_every_file(tmp_path):
    result = CliRunner().invoke(app, ["report", "--quick", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    missing = [str(p) for p in expected_files(tmp_path) if not p.is_file() or p.stat().st_size == 0]
    assert not missing
    for study in STUDIES:
        nb = nbformat.read(tmp_path / "notebooks" / f"{study.name}.ipynb", as_version=4)
        errors = [
            o
            for c in nb.cells
            if c.cell_type == "code"
            for o in c.get("outputs", [])
            if o.get("output_type") == "error"
        ]
        assert not errors, study.name
        assert (tmp_path / "notes" / f"{study.name}.md").stat().st_size > 0
    readme = (tmp_path / "README.md").read_text()
    for study in STUDIES:
        for name in study.figures:
            assert f"figures/{name}.png" in readme
        for name in study.tables:
            assert f"tables/{name}.csv" in readme
    assert "## Findings" in readme and "(published)" in readme
    assert len(readme.encode()) <= 20_000
    figures = [f for study in STUDIES for f in study.figures]
    _assert_self_contained((tmp_path / "report.html").read_text(), figures)
    for side in ("*.lock", "*-wal", "*-shm", "*-journal"):
        assert not list(tmp_path.rglob(side)), f"the quick store's {side} is left behind"
    provenance = json.loads((tmp_path / "provenance.json").read_text())
    assert provenance["quick"] is True
    assert all(s["status"] == "ok" for s in provenance["studies"])
