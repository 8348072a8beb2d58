"""effgrasp-study: cells, resumable runs, tables and bootstrap intervals."""

from __future__ import annotations

import json

import numpy as np
import pytest

from effgrasp.errors import ConfigError
from effgrasp.study import StudyOptions, bootstrap_ci, cells_of, paired_difference_ci, run_study, write_reports
from effgrasp.study import runner
from effgrasp.study.cells import STUDIES

TINY = StudyOptions(objects=1, grasps=2, nfe=2, engine="pybullet", workers=1)


def test_every_study_has_distinct_cells_and_the_paper_settings() -> None:
    for study in STUDIES:
        cells = cells_of(study)
        assert len({c.name for c in cells}) == len(cells)
        assert len({c.key(TINY) for c in cells}) == len(cells)
    main = {c.name: c for c in cells_of("main")}
    assert main["ddpm_grad"].model == "ddpm" and "energy=original" in main["ddpm_grad"].overrides
    assert "guidance=eff" in main["flow_eff"].overrides
    sens = [c for c in cells_of("sensitivity") if c.params["param"] == "scale"]
    assert [c.params["value"] for c in sens] == [0, 10, 30, 50, 100]
    # the cell's own nfe replaces the study's
    nfe5 = next(c for c in cells_of("nfe") if c.name == "flow_eff_nfe005")
    assert [o for o in nfe5.sample_overrides(TINY) if o.startswith("nfe=")] == ["nfe=5"]
    with pytest.raises(ConfigError, match="unknown study 'mian'"):
        cells_of("mian")


def test_retrained_checkpoint_makes_new_cells(tmp_path) -> None:
    ckpt = tmp_path / "flow.ckpt"
    ckpt.write_bytes(b"weights v1")
    cell = cells_of("main")[2]
    opts = StudyOptions(flow_ckpt=str(ckpt))
    before = cell.key(opts)
    ckpt.write_bytes(b"weights v2, retrained")
    assert cell.key(opts) != before


def test_cell_keys_count_checkpoints_by_content_and_find_older_keys(tmp_path, monkeypatch) -> None:
    """Bug: a key hashed the checkpoint paths as spelled, so `--flow-ckpt ./checkpoints/...`,
    an absolute path, or another --heldout-ckpt reran every finished cell (hours)."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "flow.ckpt").write_bytes(b"weights")
    cell = cells_of("main")[2]
    spelled = [StudyOptions(flow_ckpt=p) for p in ("flow.ckpt", "./flow.ckpt", str(tmp_path / "flow.ckpt"))]
    assert len({cell.key(o) for o in spelled}) == 1
    assert cell.key(StudyOptions(flow_ckpt="flow.ckpt", heldout_ckpt="other.ckpt")) == cell.key(spelled[0])
    assert len({cell.legacy_key(o) for o in spelled}) == 3  # what the old key did
    # a cell finished under its older key is found, not rerun
    old = tmp_path / "logs" / "main" / f"{cell.name}-{cell.legacy_key(spelled[1])}"
    old.mkdir(parents=True)
    (old / "cell.json").write_text("{}")
    assert runner.cell_dir(tmp_path / "logs", cell, spelled[1]) == old
    assert runner.cell_dir(tmp_path / "logs", cell, spelled[2]).name == f"{cell.name}-{cell.key(spelled[2])}"
    assert runner.run_digest(cell, spelled[0]) == runner.run_digest(cell, spelled[2])
    # real-mesh cells of the older key sampled the meshes off their centres: not taken
    real = next(c for c in cells_of("generalisation") if c.objects == "real")
    old = tmp_path / "logs" / "generalisation" / f"{real.name}-{real.legacy_key(spelled[1])}"
    old.mkdir(parents=True)
    (old / "cell.json").write_text("{}")
    assert runner.cell_dir(tmp_path / "logs", real, spelled[1]).name == f"{real.name}-{real.key(spelled[1])}"


def test_bootstrap_intervals() -> None:
    assert bootstrap_ci(np.full(10, 40.0)) == (40.0, 40.0)
    rng = np.random.default_rng(0)
    values = rng.choice([0.0, 100.0], size=30)
    lo, hi = bootstrap_ci(values)
    assert lo < values.mean() < hi and hi - lo < 50
    wide = bootstrap_ci(values[:5])
    assert wide[1] - wide[0] > hi - lo  # fewer objects, wider interval
    d, dlo, dhi = paired_difference_ci(values + 10.0, values)
    assert d == pytest.approx(10.0) and dlo == pytest.approx(10.0) and dhi == pytest.approx(10.0)


def test_study_runs_resumes_and_reports(tmp_path, monkeypatch) -> None:
    logs, results = tmp_path / "logs", tmp_path / "results"
    records = run_study("ablation", TINY, logs, results, only=["line_a"], progress=False)
    assert len(records) == 1 and records[0]["cell"] == "line_a" and records[0]["sim"]["n"] == 2
    assert records[0]["command"].startswith("effgrasp-sample ") and "guidance=none" in records[0]["command"]
    assert records[0]["commit"] and records[0]["machine"]
    table = json.loads((results / "ablation_cells.json").read_text())
    assert [r["cell"] for r in table] == ["line_a"]
    assert (results / "ablation_cells.csv").read_text().splitlines()[0].startswith("study,cell,label")

    def no_rerun(*args, **kwargs):
        raise AssertionError("a finished cell was recomputed")

    monkeypatch.setattr(runner, "_run_cell", no_rerun)
    assert len(run_study("ablation", TINY, logs, results, only=["line_a"], progress=False)) == 1
    # other settings are other cells
    with pytest.raises(AssertionError, match="recomputed"):
        run_study("ablation", StudyOptions(objects=1, grasps=3, nfe=2, engine="pybullet", workers=1), logs, results,
                  only=["line_a"], progress=False)
    from effgrasp.viz.figure import grasp_grid

    grasps = records[0]["grasps"]
    png = grasp_grid({"vanilla": grasps, "again": grasps}, tmp_path / "grid.png")
    import matplotlib.image

    image = matplotlib.image.imread(png)
    assert image.shape[1] == 2 * image.shape[0]  # one row of two 3 x 3 inch panels
    assert image[..., :3].std() > 0.05  # something was drawn
    written = write_reports(results)
    text = (results / "ablation.md").read_text()
    assert results / "ablation.md" in written and "(a) none (vanilla FM)" in text and "line_e: 67.2" in text
    from effgrasp.cli.study import _report
    from effgrasp.study.report import update_results_md

    _report(results)  # a results folder with no RESULTS.md beside it: no stray one is made
    assert not (results.parent / "RESULTS.md").exists()
    md = tmp_path / "RESULTS.md"
    md.write_text("# Results\n\nWhat we found: by hand.\n")
    update_results_md(md, [results / "ablation.md"])
    update_results_md(md, [results / "ablation.md"])  # idempotent: the block is replaced
    body = md.read_text()
    assert "What we found: by hand." in body and body.count("## Study `ablation`") == 1


def test_a_job_that_already_ran_under_another_name_is_not_rerun(tmp_path, monkeypatch, capsys) -> None:
    """The sensitivity study's default settings (s = 30, tau = 0.05, every weight 0.4,
    K = 64, ...) compose one and the same job, and the main study's vanilla flow row is
    the ablation's line (a): each runs once, the other names take its record."""
    sens = {c.name: runner.run_digest(c, TINY) for c in cells_of("sensitivity")}
    defaults = {n for n, d in sens.items() if d == sens["scale_30"]}
    assert defaults == {"scale_30", "tau_0.05", "w_erf_0.4", "w_spf_0.4", "w_srf_0.4", "K_64", "sigma_local_0.05",
                        "hand_points_2048"}
    assert sens["scale_10"] != sens["scale_30"] and sens["K_32"] != sens["K_64"]
    logs, results = tmp_path / "logs", tmp_path / "results"
    first = run_study("ablation", TINY, logs, results, only=["line_a"], progress=False)[0]

    def no_rerun(*args, **kwargs):
        raise AssertionError("a job that already ran was recomputed")

    monkeypatch.setattr(runner, "_run_cell", no_rerun)
    run_study("main", TINY, logs, results, only=["flow", "ddpm"], dry_run=True, progress=False)
    plan = capsys.readouterr().out
    assert "flow: the same job as ablation/line_a," in plan and "ddpm: effgrasp-sample" in plan
    (flow,) = run_study("main", TINY, logs, results, only=["flow"], progress=False)
    assert flow["same_run_as"] == "ablation/line_a" and flow["study"] == "main" and flow["cell"] == "flow"
    assert flow["per_object"] == first["per_object"] and flow["grasps"] == first["grasps"]
    assert json.loads((results / "main_cells.json").read_text())[0]["cell"] == "flow"
    with pytest.raises(AssertionError, match="recomputed"):  # another job (the DDPM model) still runs
        run_study("main", TINY, logs, results, only=["ddpm"], progress=False)


def test_missing_checkpoint_and_unknown_cell_are_named(tmp_path) -> None:
    opts = StudyOptions(objects=1, grasps=2, nfe=2, ddpm_ckpt=str(tmp_path / "none.ckpt"))
    with pytest.raises(FileNotFoundError, match=r"ddpm checkpoint .*none\.ckpt does not exist"):
        run_study("main", opts, tmp_path / "l", tmp_path / "r", progress=False)
    with pytest.raises(ConfigError, match="no cell named nope"):
        run_study("main", opts, tmp_path / "l", tmp_path / "r", only=["nope"], progress=False)


def test_real_objects_list_goes_beside_the_cells(tmp_path, capsys) -> None:
    """The generalisation cells sample from `<logs>/real_objects.json`: with --logs
    elsewhere, nothing is read from or written into logs/studies."""
    run_study("generalisation", StudyOptions(), tmp_path / "l", tmp_path / "r", dry_run=True, progress=False)
    out = capsys.readouterr().out
    assert f"objects_file={tmp_path / 'l' / 'real_objects.json'}" in out
    assert "logs/studies" not in out
    mine = StudyOptions(real_objects_file=str(tmp_path / "mine.json"))
    run_study("generalisation", mine, tmp_path / "l", tmp_path / "r", dry_run=True, progress=False)
    assert f"objects_file={tmp_path / 'mine.json'}" in capsys.readouterr().out


def test_real_objects_are_hand_sized_and_sample_from_an_objects_file(tmp_path) -> None:
    import trimesh

    from effgrasp.cli.sample import sample
    from effgrasp.study.objects import real_objects, write_objects_file

    entries = real_objects()
    assert len(entries) == 25 and len({e["name"] for e in entries}) == 25
    for e in entries[:6]:
        extent = trimesh.load(e["mesh_path"], force="mesh").extents.max() * e["scale"]
        assert 0.03 < extent < 0.25, (e["name"], extent)
    listing = write_objects_file(tmp_path / "objects.json", n_random=1)
    cfg = runner._compose([f"objects_file={listing}", "max_objects=2", "n=2", "nfe=2", "guidance=none",
                           f"out={tmp_path / 'g.pt'}"])
    summary = sample(cfg)
    assert summary["objects"] == 2 and summary["n"] == 4
    bad = tmp_path / "bad.json"
    bad.write_text('[{"name": "x"}]')
    from effgrasp.cli.errors import USER_ERRORS

    with pytest.raises(USER_ERRORS, match=r"entry 0 needs 'name' and 'mesh_path'"):
        sample(runner._compose([f"objects_file={bad}", "n=2", "nfe=2", "guidance=none", f"out={tmp_path / 'h.pt'}"]))


def _table(results, study: str, **options) -> None:
    results.mkdir(parents=True, exist_ok=True)
    record = {"options": {**StudyOptions().settings(), **options}}
    (results / f"{study}_cells.json").write_text(json.dumps([record]))


def test_a_run_of_other_settings_does_not_replace_a_results_table(tmp_path, capsys) -> None:
    from effgrasp.cli.study import main

    results = tmp_path / "results"
    _table(results, "main", objects=30, grasps=16)
    before = (results / "main_cells.json").read_text()
    with pytest.raises(SystemExit) as info:
        main(["main", "--objects", "1", "--grasps", "2", "--results", str(results), "--logs", str(tmp_path / "logs")])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "main table of other settings (objects=30, grasps=16; this run: objects=1, grasps=2)" in err
    assert "--replace-results" in err and (results / "main_cells.json").read_text() == before
    # The same settings (a resumed or extended run) and a dry run are let through.
    from effgrasp.cli.study import _check_results_folder

    _check_results_folder("main", StudyOptions(objects=30, grasps=16), results, replace=False)
    assert main(["main", "--objects", "1", "--results", str(results), "--logs", str(tmp_path / "logs"),
                 "--dry-run"]) == 0


def test_only_a_results_folder_feeds_the_results_page_beside_it(tmp_path, monkeypatch) -> None:
    from effgrasp.cli import study as cli
    from effgrasp.study import report

    page = tmp_path / "RESULTS.md"
    page.write_text("# Results\n")

    def fake_reports(results):
        results.mkdir(parents=True, exist_ok=True)
        (results / "main.md").write_text("# Study `main`\n")
        return [results / "main.md"]

    monkeypatch.setattr(report, "write_reports", fake_reports)
    for folder in ("smoke", "results"):
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "main_cells.json").write_text("[]")
    cli._report(tmp_path / "smoke")  # a side folder beside RESULTS.md
    assert page.read_text() == "# Results\n"
    cli._report(tmp_path / "results")
    assert "Study `main`" in page.read_text()


def test_an_interrupted_study_says_how_to_resume(tmp_path, monkeypatch, capsys) -> None:
    from effgrasp.cli import study as cli

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr("effgrasp.study.run_study", interrupted)
    assert cli.main(["main", "--results", str(tmp_path / "r"), "--logs", str(tmp_path / "l")]) == 130
    assert "the same command resumes" in capsys.readouterr().err


def _record(cell: str, **options) -> dict:
    return {"cell": cell, "options": {**StudyOptions().settings(), **options}}


def test_a_run_of_some_cells_keeps_the_tables_other_rows(tmp_path) -> None:
    """Bug: `--only flow` (or any run whose logs hold none of the published cells, as on a
    fresh clone) rewrote the table with its own cells only: 5 rows became 1."""
    from effgrasp.study.runner import table_records

    results = tmp_path / "results"
    results.mkdir()
    old = [_record(c.name) | {"old": True} for c in cells_of("main")]
    (results / "main_cells.json").write_text(json.dumps(old))
    new = [_record("flow") | {"old": False}]
    merged = table_records(results, "main", new)
    assert [r["cell"] for r in merged] == [c.name for c in cells_of("main")]
    assert [r["old"] for r in merged if r["cell"] == "flow"] == [False]
    assert sum(r["old"] for r in merged) == len(old) - 1
    # rows of other settings are another table's: not kept
    (results / "main_cells.json").write_text(json.dumps([_record("ddpm", grasps=99)]))
    assert [r["cell"] for r in table_records(results, "main", new)] == ["flow"]


def test_study_folders_and_report_inputs_are_checked_before_any_cell(tmp_path, capsys) -> None:
    """Bug: --results FILE sampled and simulated every cell, then crashed in mkdir; an
    empty or missing --results made `report` print nothing and exit 0."""
    from effgrasp.cli.study import main

    a_file = tmp_path / "afile"
    a_file.write_text("x")
    for argv, words in ((["main", "--results", str(a_file)], "--results"),
                        (["main", "--logs", str(a_file)], "--logs"),
                        (["main", "--logs", str(a_file / "sub")], "is a file, not a folder"),
                        (["main", "--logs", str(tmp_path / "res" / "logs"), "--results", str(tmp_path / "res")],
                         "is inside --results"),
                        (["report", "--results", str(tmp_path / "none")], "no such folder")):
        with pytest.raises(SystemExit) as info:
            main(argv + ["--objects", "1", "--grasps", "1"])
        assert info.value.code == 2
        assert words in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit):
        main(["report", "--results", str(tmp_path / "empty")])
    assert "no <study>_cells.json there" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["main", "--split", "foo"])
    assert "invalid choice: 'foo'" in capsys.readouterr().err


def test_report_names_a_corrupt_table_and_writes_no_page(tmp_path, capsys) -> None:
    """Bug: `effgrasp-study report` over a truncated or hand-edited table ended in a
    JSONDecodeError / KeyError traceback."""
    from pathlib import Path

    from effgrasp.cli.study import main

    docs = Path(__file__).resolve().parents[1] / "docs" / "results"
    good = json.loads((docs / "ablation_cells.json").read_text())
    for body, words in (('[{"cell": "a", ', "not valid JSON"), ('{"cells": []}', "expected a JSON list"),
                        (json.dumps([{"cell": "a"}]), "record 0 lacks label, options, sim, per_object")):
        results = tmp_path / f"r{len(words)}" / "results"
        results.mkdir(parents=True)
        (results / "ablation_cells.json").write_text(json.dumps(good))
        (results / "main_cells.json").write_text(body)
        with pytest.raises(SystemExit) as info:
            main(["report", "--results", str(results)])
        err = capsys.readouterr().err
        assert info.value.code == 2 and "main_cells.json" in err and words in err, err
        assert "Traceback" not in err
        assert not (results / "ablation.md").exists()  # every table is read and checked before any page


def test_report_keeps_the_figure_whose_grasp_files_are_not_here(tmp_path) -> None:
    """Bug: `effgrasp-study report` on a fresh clone dropped the qualitative figure's link
    from main.md (its grasp files live in the git-ignored logs), though the PNG was kept."""
    import shutil
    from pathlib import Path

    docs = Path(__file__).resolve().parents[1] / "docs" / "results"
    results = tmp_path / "results"
    results.mkdir()
    records = json.loads((docs / "main_cells.json").read_text())
    for r in records:  # as on a fresh clone: the cells' grasp files are not there
        r["grasps"] = str(tmp_path / "logs" / r["cell"] / "grasps.pt")
    (results / "main_cells.json").write_text(json.dumps(records))
    shutil.copy(docs / "qualitative.png", results)
    write_reports(results)
    assert "![grasps](qualitative.png)" in (results / "main.md").read_text()


def test_div_is_a_dash_where_it_is_undefined() -> None:
    from effgrasp.study.report import _table

    row = {"label": "x", "sim": {"div": 0.0, "div_objects": 0, "pen_mm": 1.0, "n": 2}, "per_object": []}
    assert "| 1.00 | - |" in _table([row])
    assert "| 1.00 | 0.250 |" in _table([{**row, "sim": {**row["sim"], "div": 0.25, "div_objects": 1}}])


def test_one_object_gives_no_interval_and_an_empty_only_is_refused(capsys) -> None:
    """Bugs: one object printed `50.0 [50.0, 50.0]` as a 95 % interval; `--only ""` ran
    every cell and `--only flow,` looked for a cell named ''."""
    from effgrasp.cli.study import main
    from effgrasp.study.report import _metric_cell

    assert all(np.isnan(bootstrap_ci(np.array([50.0]))))
    assert _metric_cell({"per_object": [{"name": "a", "suc6_pybullet": 50.0}]}, "suc6_pybullet") == "50.0 [-]"
    for only in ("", "flow,"):
        with pytest.raises(SystemExit) as info:
            main(["main", "--only", only, "--dry-run"])
        assert info.value.code == 2 and "expected comma-separated cell names" in capsys.readouterr().err
