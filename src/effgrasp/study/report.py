"""Turn the studies' cell tables into Markdown tables and PNG figures under docs/results/.

Intervals: 95 % percentile bootstrap over objects (the unit a new object is drawn from):
each resample draws the study's objects with replacement and averages their per-object
rates (every object has the same number of grasps). Paired differences between two
cells resample the same objects for both, since every cell samples the same objects.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..atomic import atomic_write_bytes
from ..errors import InputError
from ..sim.report import div_measured

__all__ = ["bootstrap_ci", "paired_difference_ci", "per_object_values", "update_results_md", "write_reports",
           "PAPER_DEXGRASPNET"]

BEGIN, END = "<!-- studies:begin (written by effgrasp-study report) -->", "<!-- studies:end -->"

#: The paper's DexGraspNet rows (Table 1 and Table 3), for the direction of each claim.
PAPER_DEXGRASPNET = {
    "main": {"ddpm_grad": {"suc6": 53.6, "suc1": 90.4, "pen_mm": 21.5, "div": 0.22, "label": "DGA"},
             "flow_eff": {"suc6": 67.2, "suc1": 91.2, "pen_mm": 20.7, "div": 0.16, "label": "EFF-Grasp"}},
    "ablation": {"line_a": (47.0, 90.7, 17.1, 0.16), "line_b": (48.0, 91.2, 16.0, 0.16),
                 "line_c": (45.5, 90.4, 14.7, 0.15), "line_d": (47.1, 90.8, 15.4, 0.15),
                 "line_e": (67.2, 91.2, 20.7, 0.16), "line_f": (66.7, 91.1, 20.7, 0.16)},
}

METRICS = (("suc6_pybullet", "Suc.6 pb"), ("suc6_mujoco", "Suc.6 MJ"), ("suc1_pybullet", "Suc.1 pb"),
           ("suc1_mujoco", "Suc.1 MJ"), ("valid_pybullet", "valid pb"), ("valid_mujoco", "valid MJ"))


def bootstrap_ci(values: np.ndarray, n_boot: int = 2000, seed: int = 0, level: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of `values (n_objects,)`; NaN for fewer
    than two objects (resampling one object gives it back every time: a zero-width
    "interval" that says nothing)."""
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    if values.size < 2:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    means = values[rng.integers(0, values.size, (n_boot, values.size))].mean(axis=1)
    lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def paired_difference_ci(a: np.ndarray, b: np.ndarray, n_boot: int = 2000, seed: int = 0,
                         level: float = 0.95) -> tuple[float, float, float]:
    """Mean of a - b over objects and its paired bootstrap interval; a, b (n_objects,)."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    d = d[np.isfinite(d)]
    lo, hi = bootstrap_ci(d, n_boot, seed, level)
    return float(d.mean()) if d.size else float("nan"), lo, hi


def per_object_values(record: dict, metric: str) -> np.ndarray:
    """(n_objects,) per-object values of `metric` of a cell record, in object-name order."""
    rows = sorted(record.get("per_object", []), key=lambda o: o["name"])
    engine = record.get("options", {}).get("engine")
    out = []
    for o in rows:
        value = o.get(metric)
        if value is None and "_" in metric:  # a single-engine run stores the bare metric
            base, eng = metric.rsplit("_", 1)
            value = o.get(base) if eng == engine else None
        out.append(np.nan if value is None else float(value))
    return np.asarray(out, dtype=float)


def _fmt(x: float | None, digits: int = 1) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def _metric_cell(record: dict, metric: str) -> str:
    values = per_object_values(record, metric)
    if not np.isfinite(values).any():
        return "-"
    lo, hi = bootstrap_ci(values)
    if not np.isfinite(lo):
        return f"{np.nanmean(values):.1f} [-]"  # one object: no interval over objects
    return f"{np.nanmean(values):.1f} [{lo:.1f}, {hi:.1f}]"


def _table(records: list[dict], extra: list[tuple[str, str]] | None = None) -> str:
    head = ["cell", *[m for _, m in METRICS], "Pen mm", "Div", "agree %", "ms / grasp", "n"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in records:
        sim = r.get("sim", {})
        cells = [r["label"], *[_metric_cell(r, key) for key, _ in METRICS], _fmt(sim.get("pen_mm"), 2),
                 _fmt(sim.get("div") if div_measured(sim) else None, 3), _fmt(sim.get("agreement")), _fmt(r.get("ms_per_grasp")),
                 str(sim.get("n", "-"))]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _paper_rows(study: str) -> str:
    paper = PAPER_DEXGRASPNET.get(study)
    if not paper:
        return ""
    lines = ["", "The paper's DexGraspNet figures (Suc.6 / Suc.1 / Pen mm / Div), for the direction of each "
             "claim, not the values (another dataset, hand model and simulator set-up):", ""]
    for name, row in paper.items():
        if isinstance(row, dict):
            lines.append(f"- {row['label']} ({name}): {row['suc6']} / {row['suc1']} / {row['pen_mm']} / {row['div']}")
        else:
            lines.append(f"- {name}: {' / '.join(str(v) for v in row)}")
    return "\n".join(lines)


def _nanmean(values: np.ndarray) -> float:
    """Mean of the finite values, nan when there are none (without numpy's warning)."""
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if finite.size else float("nan")


def _plot_nfe(records: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6))
    for method, marker, colour in (("flow_eff", "o", "tab:blue"), ("ddpm_grad", "s", "tab:green")):
        rows = sorted((r for r in records if r["params"].get("method") == method), key=lambda r: r["params"]["nfe"])
        if not rows:
            continue
        nfe = [r["params"]["nfe"] for r in rows]
        ms = [r["ms_per_grasp"] for r in rows]
        pen = [r["sim"].get("pen_mm", np.nan) for r in rows]
        lines = [(f"{method} Suc.6 ({engine})", [_nanmean(per_object_values(r, f"suc6_{engine}")) for r in rows],
                  dict(linestyle=style, marker=marker, color=colour))
                 for engine, style in (("pybullet", "-"), ("mujoco", ":"))]
        lines.append((f"{method} Pen (mm)", pen, dict(linestyle="--", marker=marker, color=colour, alpha=0.4)))
        for ax, x in zip(axes, (nfe, ms)):
            for label, y, kwargs in lines:
                if np.isfinite(y).any():  # a single-engine study has no MuJoCo line
                    ax.plot(x, y, label=label, **kwargs)
    axes[0].set_xlabel("NFE")
    axes[1].set_xlabel("ms per grasp (sampling, CPU)")
    for ax in axes:
        ax.set_xscale("log")
        ax.set_ylabel("Suc.6 %  /  Pen mm")
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8)  # below both panels: no curve hidden
    fig.tight_layout(rect=(0, 0.14, 1, 1))
    _save(fig, path)


def _plot_sensitivity(records: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    params = sorted({r["params"]["param"] for r in records})
    if not params:
        return
    fig, axes = plt.subplots(1, len(params), figsize=(3.2 * len(params), 3.2), squeeze=False)
    for ax, param in zip(axes[0], params):
        rows = sorted((r for r in records if r["params"]["param"] == param), key=lambda r: r["params"]["value"])
        x = [r["params"]["value"] for r in rows]
        for metric, label in (("suc6_pybullet", "Suc.6 pb"), ("suc6_mujoco", "Suc.6 MJ"), ("valid_pybullet", "valid")):
            ax.plot(x, [np.nanmean(per_object_values(r, metric)) for r in rows], "-o", label=label)
        # markers too: a parameter run at one value (--only) is a single point, which a bare line does not draw
        ax.plot(x, [r["sim"].get("pen_mm", np.nan) for r in rows], "--s", color="grey", markersize=3, label="Pen mm")
        ax.set_title(param)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    _save(fig, path)


def _save(fig, path: Path) -> None:
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    atomic_write_bytes(path, buf.getvalue())
    import matplotlib.pyplot as plt

    plt.close(fig)


def _claims(records: list[dict]) -> str:
    """Paired differences for the main study's claims (flow + EFF vs the others)."""
    by = {r["cell"]: r for r in records}
    lines = []
    for other in ("ddpm_grad", "flow", "flow_grad", "ddpm"):
        if "flow_eff" not in by or other not in by:
            continue
        for metric in ("suc6_pybullet", "suc6_mujoco", "valid_pybullet"):
            a, b = per_object_values(by["flow_eff"], metric), per_object_values(by[other], metric)
            if a.size != b.size or not np.isfinite(a).any():
                continue
            d, lo, hi = paired_difference_ci(a, b)
            interval = f"[{lo:+.1f}, {hi:+.1f}]" if np.isfinite(lo) else "[-: one object]"
            lines.append(f"- flow_eff - {other}, {metric}: {d:+.1f} points {interval}")
    return "\n".join(lines)


def _qualitative(records: list[dict], path: Path, max_objects: int = 4) -> Path | None:
    """Vanilla and guided grasps of the first objects, side by side (needs the grasp files)."""
    from ..viz.figure import grasp_grid

    by = {r["cell"]: r for r in records}
    short = {"flow": "flow, vanilla", "flow_eff": "flow + EFF", "ddpm_grad": "DDPM + gradient"}
    columns = {short[c]: Path(by[c]["grasps"]) for c in short
               if c in by and by[c].get("grasps") and Path(by[c]["grasps"]).is_file()}
    if len(columns) < 2:
        return None
    return grasp_grid(columns, path, max_objects=max_objects)


def write_reports(results: Path) -> list[Path]:
    """For every `<study>_cells.json` under `results`: `<study>.md` (and a PNG where the
    study has a figure). Returns the files written."""
    results = Path(results)
    written = []
    tables = {table: _read_table(table) for table in sorted(results.glob("*_cells.json"))}  # all, before any page
    for table, records in tables.items():
        if records:
            written += _write_study(results, table.name[: -len("_cells.json")], records)
    return written


#: What every record of a table must hold for its page (`_write_study`, `_table`).
_RECORD_FIELDS = ("cell", "label", "options", "sim", "per_object")
_OPTION_FIELDS = ("objects", "split", "grasps", "nfe", "seed", "engine")


def _read_table(table: Path) -> list[dict]:
    """The records of a `<study>_cells.json`.

    Raises:
        InputError: the file is not JSON, not a list of records, or a record lacks a field
            its page prints.
    """
    try:
        records = json.loads(table.read_text())
    except (UnicodeDecodeError, ValueError) as exc:
        raise InputError(f"{table}: not valid JSON ({exc}); run the study into this folder again, or move the "
                         f"file away") from exc
    if not isinstance(records, list) or not all(isinstance(r, dict) for r in records):
        raise InputError(f"{table}: expected a JSON list of cell records, got {type(records).__name__}")
    for i, r in enumerate(records):
        missing = [k for k in _RECORD_FIELDS if k not in r]
        missing += [f"options.{k}" for k in _OPTION_FIELDS if k not in (r.get("options") or {})] if not missing else []
        if missing:
            raise InputError(f"{table}: record {i} lacks {', '.join(missing)}: not a table effgrasp-study wrote; "
                             f"run the study into this folder again, or move the file away")
    return records


def _write_study(results: Path, study: str, records: list[dict]) -> list[Path]:
    """`<study>.md` (and its figure) from one table's records; returns the files written."""
    written = []
    opts = records[0]["options"]
    parts = [f"# Study `{study}`", "",
             f"{len(records)} cells; {opts['objects']} objects of the synthetic {opts['split']} split x "
             f"{opts['grasps']} grasps, NFE {opts['nfe']} unless the cell sets it, seed {opts['seed']}, "
             f"engine {opts['engine']}. Rates in %, with 95 % bootstrap intervals over objects.", "",
             f"    effgrasp-study {study} --objects {opts['objects']} --grasps {opts['grasps']} --nfe {opts['nfe']}",
             "", _table(records), _paper_rows(study)]
    if study == "main":
        parts += ["", "Paired differences (same objects, bootstrap over objects):", "", _claims(records)]
        grid = _qualitative(records, results / "qualitative.png")
        if grid is None and (results / "qualitative.png").is_file():
            # the grasp files live in the (git-ignored) logs: keep the figure drawn when they existed
            grid = results / "qualitative.png"
        if grid is not None:
            parts += ["", f"![grasps]({grid.name})"]
            written.append(grid)
    figure = None
    if study == "nfe":
        figure = results / "nfe.png"
        _plot_nfe(records, figure)
    elif study == "sensitivity":
        figure = results / "sensitivity.png"
        _plot_sensitivity(records, figure)
    if figure is not None and figure.is_file():
        parts += ["", f"![{study}]({figure.name})"]
        written.append(figure)
    out = results / f"{study}.md"
    atomic_write_bytes(out, ("\n".join(parts) + "\n").encode())
    written.append(out)
    return written


def update_results_md(path: Path, study_pages: list[Path]) -> Path:
    """Put the study pages between the markers of docs/RESULTS.md (created if absent);
    the text outside the markers (the findings, written by hand) is kept."""
    path = Path(path)
    text = path.read_text() if path.is_file() else f"# Results\n\n{BEGIN}\n{END}\n"
    if BEGIN not in text or END not in text:
        text = text.rstrip() + f"\n\n{BEGIN}\n{END}\n"
    blocks = []
    for page in study_pages:
        body = page.read_text().replace("](", f"]({page.parent.name}/") if page.parent != path.parent else page.read_text()
        blocks.append("\n".join(("#" + line) if line.startswith("#") else line for line in body.splitlines()))
    head, rest = text.split(BEGIN, 1)
    tail = rest.split(END, 1)[1]
    atomic_write_bytes(path, (head + BEGIN + "\n" + "\n\n".join(blocks) + "\n" + END + tail).encode())
    return path
