"""Training curves of runs to one PNG, from their TensorBoard logs.

    python -m effgrasp.viz.curves logs/synthetic_small/runs/<date> --label flow \\
        logs/ddpm_baseline/runs/<date> --label ddpm --out docs/training_curves.png

One panel per run (their losses have different units: the flow model's summed squared
velocity error, DDPM's L1 noise error): train loss per epoch and val loss per
validation against the global step, and the simulated vanilla / guided Suc.6 of the
validation callbacks where they ran.
"""

from __future__ import annotations

import argparse
import io
from pathlib import Path

from ..atomic import atomic_write_bytes

__all__ = ["read_scalars", "plot_runs", "main"]


def read_scalars(run_dir: str | Path, tags: tuple[str, ...]) -> dict[str, list[tuple[int, float]]]:
    """(step, value) series of `tags` from every TensorBoard event file under `run_dir`.

    Raises:
        FileNotFoundError: no event file under `run_dir`.
    """
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    files = sorted(Path(run_dir).rglob("events.out.tfevents.*"))
    if not files:
        raise FileNotFoundError(f"{run_dir}: no TensorBoard event file (events.out.tfevents.*) under it")
    out: dict[str, list[tuple[int, float]]] = {t: [] for t in tags}
    for f in files:
        acc = EventAccumulator(str(f), size_guidance={"scalars": 0})
        acc.Reload()
        for tag in tags:
            if tag in acc.Tags().get("scalars", []):
                out[tag] += [(e.step, e.value) for e in acc.Scalars(tag)]
    return {t: sorted(set(v)) for t, v in out.items()}


def plot_runs(runs: list[tuple[str, Path]], out: str | Path) -> Path:
    """One panel per (label, run dir); writes the PNG atomically and returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tags = ("train/loss_epoch", "val/loss", "val/vanilla/suc6", "val/guided/suc6")
    fig, axes = plt.subplots(1, len(runs), figsize=(6 * len(runs), 4), squeeze=False)
    for ax, (label, run) in zip(axes[0], runs):
        s = read_scalars(run, tags)
        for tag, style in (("train/loss_epoch", "-"), ("val/loss", "-o")):
            if s[tag]:
                x, y = zip(*s[tag])
                ax.plot(x, y, style, markersize=3, label=tag)
        ax.set_xlabel("step")
        ax.set_ylabel("loss")
        ax.set_title(label)
        ax.grid(alpha=0.3)
        if s["val/vanilla/suc6"] or s["val/guided/suc6"]:
            twin = ax.twinx()
            for tag, colour in (("val/vanilla/suc6", "tab:green"), ("val/guided/suc6", "tab:red")):
                if s[tag]:
                    x, y = zip(*s[tag])
                    twin.plot(x, y, "s--", color=colour, markersize=4, label=tag)
            twin.set_ylabel("Suc.6 % (validation callbacks)")
            twin.legend(loc="upper center", fontsize=7)
        ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    atomic_write_bytes(Path(out), buf.getvalue())
    return Path(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m effgrasp.viz.curves", description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="run directories (with a tensorboard/ folder)")
    p.add_argument("--label", action="append", default=[], help="a label per run, in order")
    p.add_argument("--out", required=True, help="the PNG to write")
    args = p.parse_intermixed_args(argv)
    labels = args.label + [Path(r).name for r in args.runs[len(args.label):]]
    print(plot_runs(list(zip(labels, map(Path, args.runs))), args.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
