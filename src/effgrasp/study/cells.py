"""The paper's experiments as lists of cells: one `effgrasp-sample` run each.

A cell is a set of `effgrasp-sample` overrides (model, guidance, energy, steps) on the
shared settings of a study run (`StudyOptions`: split, objects, grasps per object, NFE,
seed, engine). Every cell of a study samples the same objects with the same seed, so
rows differ only in what the cell changes.

Studies (paper section in brackets):
- `main` (Tables 1-2): DDPM, DDPM + gradient guidance (DGA style), flow matching, flow +
  gradient guidance, flow + energy-field guidance.
- `nfe` (Fig. 5): flow + EFF and DDPM + gradient guidance at NFE 5, 10, 20, 50, 100.
- `ablation` (Table 3): lines a-f of the energy terms under EFF guidance.
- `sensitivity` (appendix): s, tau, each weight, and K, sigma_local, hand points (ours).
- `generalisation` (cross-dataset table): the shipped models on real meshes of
  pybullet_data no training shape resembles (`effgrasp.study.objects`).
"""

from __future__ import annotations

import functools
import hashlib
import json
from pathlib import Path
from dataclasses import asdict, dataclass, field

from ..errors import ConfigError

__all__ = ["Cell", "StudyOptions", "STUDIES", "cells_of"]

#: The rows of the main comparison: (name, label, model, overrides).
MAIN_ROWS = (
    ("ddpm", "DDPM", "ddpm", ("guidance=none",)),
    ("ddpm_grad", "DDPM + gradient guidance (DGA)", "ddpm", ("guidance=gradient", "energy=original")),
    ("flow", "Flow matching", "flow", ("guidance=none",)),
    ("flow_grad", "Flow matching + gradient guidance", "flow", ("guidance=gradient", "energy=eff")),
    ("flow_eff", "Flow matching + energy-field guidance (EFF-Grasp)", "flow", ("guidance=eff", "energy=eff")),
)

NFES = (5, 10, 20, 50, 100)

#: The families experiment synthetic_small_heldout trains without (the non-convex ones).
HELDOUT_FAMILIES = ("mug", "torus", "l_shape")

#: Paper Table 3: (line, label, energy config).
ABLATION_LINES = (
    ("a", "(a) none (vanilla FM)", None),
    ("b", "(b) SRF", "srf"),
    ("c", "(c) ERF", "erf"),
    ("d", "(d) SRF + ERF", "srf_erf"),
    ("e", "(e) SRF + ERF + SPF", "eff"),
    ("f", "(f) all three, DGA's original forms", "original"),
)

SENSITIVITY = {
    "scale": ("guidance.scale", (0, 10, 30, 50, 100)),
    "tau": ("guidance.tau", (0.01, 0.05, 0.1, 0.5, 1.0)),
    "w_erf": ("energy.w_erf", (0.1, 0.25, 0.4, 0.5, 1.0)),
    "w_spf": ("energy.w_spf", (0.1, 0.25, 0.4, 0.5, 1.0)),
    "w_srf": ("energy.w_srf", (0.1, 0.25, 0.4, 0.5, 1.0)),
    "K": ("guidance.num_proposals", (8, 16, 32, 64, 128)),
    "sigma_local": ("guidance.sigma_local", (0.02, 0.05, 0.1)),
    # ours too: the hand points the energies read, which set the guidance's cost with K
    "hand_points": ("n_surface_points", (512, 1024, 2048)),
}


@functools.lru_cache(maxsize=16)
def _digest(path: str, size: int, mtime_ns: int) -> str:
    h = hashlib.sha1()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:12]


def file_digest(path: str | Path) -> str | None:
    """Content hash of a file (cached per size and mtime), None when it does not exist."""
    p = Path(path)
    if not p.is_file():
        return None
    st = p.stat()
    return _digest(str(p.resolve()), st.st_size, st.st_mtime_ns)


_CHECKPOINT_PATHS = ("flow_ckpt", "ddpm_ckpt", "heldout_ckpt")


@dataclass(frozen=True)
class StudyOptions:
    """Settings shared by every cell of a study run.

    Attributes:
        split: dataset split whose objects are sampled.
        objects: number of objects (the split's first, in `objects()` order: name
            order for the synthetic objects, one scale each).
        grasps: grasps per object.
        nfe: sampling steps where the cell does not set them.
        seed: sampling seed (the same for every cell).
        engine: simulation engine(s): "pybullet", "mujoco" or "both".
        workers: simulation processes (None: all cores).
        flow_ckpt, ddpm_ckpt: the two checkpoints.
        n_surface_points: hand points of the energies.
        real_objects_file: where the generalisation study's list of real meshes is
            written (`effgrasp.study.objects`); None: `real_objects.json` in the
            study's logs folder (`run_study` fills it in).
    """

    split: str = "test"
    objects: int = 30
    grasps: int = 16
    nfe: int = 100
    seed: int = 0
    engine: str = "both"
    workers: int | None = None
    flow_ckpt: str = "checkpoints/synthetic_small.ckpt"
    ddpm_ckpt: str = "checkpoints/synthetic_small_ddpm.ckpt"
    n_surface_points: int = 2048
    real_objects_file: str | None = None
    heldout_ckpt: str = "checkpoints/synthetic_small_heldout.ckpt"

    def checkpoint(self, model: str) -> str:
        """The checkpoint of a cell's model ("flow", "ddpm" or "heldout")."""
        return {"flow": self.flow_ckpt, "ddpm": self.ddpm_ckpt, "heldout": self.heldout_ckpt}[model]

    def settings(self) -> dict:
        """What decides a cell's result (workers does not)."""
        d = asdict(self)
        d.pop("workers")
        d.pop("real_objects_file")  # a location; the list's content is fixed by the code
        return d


@dataclass(frozen=True)
class Cell:
    """One `effgrasp-sample` run of a study.

    Attributes:
        study: the study's name.
        name: the cell's name within the study (a file name).
        label: how tables print it.
        model: "flow", "ddpm" or "heldout" (which checkpoint; "heldout" is the flow model
            trained without the held-out families, experiment synthetic_small_heldout).
        overrides: `effgrasp-sample` overrides on top of the study options.
        params: what the cell varies, for tables and figures (e.g. {"nfe": 20}).
        objects: "split" (the study's dataset split), "heldout" (that split's objects of
            the held-out families `HELDOUT_FAMILIES`), "seen" (its other objects) or
            "real" (the real meshes of
            `effgrasp.study.objects`, every one of them, `grasps` each).
    """

    study: str
    name: str
    label: str
    model: str
    overrides: tuple[str, ...]
    params: dict = field(default_factory=dict)
    objects: str = "split"

    def key(self, options: StudyOptions) -> str:
        """A short hash of everything that decides the result, the checkpoint's content
        included (a retrained model makes new cells): the cell's directory suffix. The
        checkpoints count by content only: `./checkpoints/x.ckpt`, an absolute path or a
        copy of the file are the same cell, and another model's path changes nothing."""
        settings = {k: v for k, v in options.settings().items() if k not in _CHECKPOINT_PATHS}
        return self._hash(options, settings)

    def legacy_key(self, options: StudyOptions) -> str:
        """The key of releases before 2026-12-18, which hashed the three checkpoint paths as
        spelled (`runner.cell_dir` still finds cells finished under it)."""
        return self._hash(options, options.settings())

    def _hash(self, options: StudyOptions, settings: dict) -> str:
        ckpt = options.checkpoint(self.model)
        blob = json.dumps({"overrides": self.overrides, "model": self.model, "weights": file_digest(ckpt),
                           **settings, **({"objects": self.objects} if self.objects != "split" else {})},
                          sort_keys=True)
        return hashlib.sha1(blob.encode()).hexdigest()[:8]

    def sample_overrides(self, options: StudyOptions) -> list[str]:
        """The full override list of `effgrasp-sample` for this cell (before `out=`)."""
        ckpt = options.checkpoint(self.model)
        if self.objects == "real":
            where = [f"objects_file={options.real_objects_file}"]
        else:
            where = ["data=synthetic", f"split={options.split}", f"max_objects={options.objects}"]
            if self.objects == "heldout":
                where.append(f"data.families=[{','.join(HELDOUT_FAMILIES)}]")
            elif self.objects == "seen":
                where.append(f"data.exclude_families=[{','.join(HELDOUT_FAMILIES)}]")
        base = [
            *where, f"n={options.grasps}", f"nfe={options.nfe}", f"seed={options.seed}", f"ckpt_path={ckpt}",
            "evaluate=true", f"eval_engine={options.engine}", f"n_surface_points={options.n_surface_points}",
        ]
        if options.workers is not None:
            base.append(f"eval_workers={options.workers}")
        # a cell's own setting wins over the study's (e.g. nfe in the efficiency study)
        mine = {o.split("=", 1)[0] for o in self.overrides}
        return [o for o in base if o.split("=", 1)[0] not in mine] + list(self.overrides)


def _main(study: str = "main") -> list[Cell]:
    return [Cell(study, name, label, model, overrides) for name, label, model, overrides in MAIN_ROWS]


def _nfe() -> list[Cell]:
    out = []
    for nfe in NFES:
        out.append(Cell("nfe", f"flow_eff_nfe{nfe:03d}", f"Flow + EFF, NFE {nfe}", "flow",
                        ("guidance=eff", "energy=eff", f"nfe={nfe}"), {"method": "flow_eff", "nfe": nfe}))
        out.append(Cell("nfe", f"ddpm_grad_nfe{nfe:03d}", f"DDPM + gradient, NFE {nfe}", "ddpm",
                        ("guidance=gradient", "energy=original", f"nfe={nfe}"), {"method": "ddpm_grad", "nfe": nfe}))
    return out


def _ablation() -> list[Cell]:
    out = []
    for line, label, energy in ABLATION_LINES:
        overrides = ("guidance=none",) if energy is None else ("guidance=eff", f"energy={energy}")
        out.append(Cell("ablation", f"line_{line}", label, "flow", overrides, {"line": line}))
    return out


def _sensitivity() -> list[Cell]:
    out = []
    for param, (key, values) in SENSITIVITY.items():
        for value in values:
            out.append(Cell("sensitivity", f"{param}_{value:g}", f"{param} = {value:g}", "flow",
                            ("guidance=eff", "energy=eff", f"{key}={value}"), {"param": param, "value": value}))
    return out


def _generalisation() -> list[Cell]:
    """The shipped models on real meshes (`effgrasp.study.objects`), vanilla and guided."""
    rows = [(n, lab, m, o) for n, lab, m, o in MAIN_ROWS if n != "flow_grad"]
    real = [Cell("generalisation", f"real_{name}", f"{label}, real meshes", model, overrides,
                 {"row": name, "objects": "real"}, objects="real") for name, label, model, overrides in rows]
    held = []
    for fams in ("heldout", "seen"):
        for name, label, guidance in (("flow", "vanilla", ("guidance=none",)),
                                      ("flow_eff", "EFF", ("guidance=eff", "energy=eff"))):
            for model, trained in (("flow", "all"), ("heldout", "without")):
                what = "mug/torus/L-shape" if fams == "heldout" else "other families"
                held.append(Cell("generalisation", f"{fams}_{trained}_{name}",
                                 f"{what}, trained {'on all' if trained == 'all' else 'without mug/torus/L'}, {label}",
                                 model, guidance, {"row": name, "objects": fams, "trained": trained}, objects=fams))
    return real + held


STUDIES = {"main": _main, "nfe": _nfe, "ablation": _ablation, "sensitivity": _sensitivity,
           "generalisation": _generalisation}


def cells_of(study: str) -> list[Cell]:
    """The cells of a study.

    Raises:
        ConfigError: unknown study (the message lists the known ones).
    """
    if study not in STUDIES:
        raise ConfigError(f"unknown study {study!r}; expected one of {', '.join(STUDIES)}")
    return STUDIES[study]()
