"""effgrasp-data export / verify and effgrasp-bench refuse, before any work, outputs that
would destroy a dataset's files or cannot be written, and arguments they cannot use."""

from __future__ import annotations

import pytest

from effgrasp.cli.bench import main as bench_main
from effgrasp.cli.data import main as data_main


@pytest.fixture
def dataset(tmp_path):
    root = tmp_path / "mini"
    (root / "shards").mkdir(parents=True)
    for name in ("synthetic_shadowhand.pt", "grasp.json", "manifest.json", "shards/obj_000.pt"):
        (root / name).write_bytes(b"original " + name.encode())
    return root


@pytest.mark.parametrize("args, match", [
    (["export", "{d}", "--out", "{d}/synthetic_shadowhand.pt"], "is also an input"),
    (["export", "{d}", "--out", "{d}/grasp.json"], "is also an input"),
    (["export", "{d}", "--out", "{d}/shards/obj_000.pt"], "is also an input"),
    (["export", "{d}", "--out", "{d}"], "is a directory"),
    (["export", "{d}", "--out", "{t}/gt.json"], "a grasp file is a torch file, not JSON"),
    (["export", "{d}", "--out", "{t}/gt.pt", "--limit", "0"], "--limit must be >= 1, got 0"),
    (["verify", "{d}", "--json", "{d}/grasp.json"], "is also an input"),
    (["verify", "{d}", "--json", "{t}"], "is a directory"),
])
def test_dataset_outputs_that_would_destroy_files_are_refused(dataset, args, match, capsys) -> None:
    argv = [a.format(d=dataset, t=dataset.parent) for a in args]
    assert data_main(argv) == 2
    assert match in capsys.readouterr().err
    for path in dataset.rglob("*"):
        if path.is_file():
            assert path.read_bytes() == b"original " + str(path.relative_to(dataset)).encode()


@pytest.mark.parametrize("args, match", [
    (["--only", ""], "--only names no benchmark"),
    (["--only", "hand", "--device", "bogus"], "--device bogus: not usable here"),
    (["--only", "hand", "--out", "{t}"], "is a directory"),
    (["--only", "hand", "--out", "{t}/a_file/x.json"], "a_file is a file, not a folder"),
])
def test_bench_arguments_are_checked_before_it_runs(tmp_path, args, match, capsys) -> None:
    (tmp_path / "a_file").write_text("not a folder")
    with pytest.raises(SystemExit) as info:
        bench_main([a.format(t=tmp_path) for a in args])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert match in err and "[effgrasp-bench] hand ..." not in err  # nothing ran


def test_every_listed_benchmark_has_a_run() -> None:
    """Bug: the validation set's module (no `run`) was listed, so a plain `effgrasp-bench`
    (`make bench`) ran minutes of benchmarks and then died with an AttributeError."""
    import importlib

    from effgrasp.cli.bench import available_benchmarks

    names = available_benchmarks()
    assert "validation" not in names and {"energy", "sampler", "sim"} <= set(names)
    for name in names:
        assert callable(getattr(importlib.import_module(f"effgrasp.benchmarks.{name}"), "run", None)), name
    # ...and the modules left out are helpers, not benchmarks hidden from `make bench`.
    import pkgutil

    from effgrasp import benchmarks

    for module in pkgutil.iter_modules(benchmarks.__path__):
        if module.name not in names:
            assert not hasattr(importlib.import_module(f"effgrasp.benchmarks.{module.name}"), "run"), module.name


def test_a_failing_benchmark_keeps_the_others_results(tmp_path, monkeypatch, capsys) -> None:
    import json

    from effgrasp.benchmarks import hand, mesh

    def broken(**_):
        raise RuntimeError("out of memory")

    monkeypatch.setattr(hand, "run", broken)
    monkeypatch.setattr(mesh, "run", lambda cases="": {"ms": 1.0})
    out = tmp_path / "b.json"
    assert bench_main(["--only", "hand,mesh", "--out", str(out)]) == 1
    doc = json.loads(capsys.readouterr().out)
    assert doc["results"]["hand"]["error"] == "RuntimeError: out of memory"
    assert doc["results"]["mesh"]["ms"] == 1.0 and json.loads(out.read_text()) == doc
