"""Hydra plumbing shared by the Hydra CLIs: where `conf/` is, resolvers, run-dir helpers."""

from __future__ import annotations

import logging
import os
import shutil
import time
from pathlib import Path

from omegaconf import OmegaConf

from ..errors import ConfigError

__all__ = ["CONF_DIR", "chosen_run_dir", "conf_dir", "end_failed_sweep_job", "end_refused_job", "find_last_checkpoint",
           "log_to_job_file", "note_job_start", "note_launch", "project_fallback", "register_resolvers",
           "remove_refused_run_dir", "run_identity"]


def conf_dir() -> Path:
    """The `conf/` folder: `$EFFGRASP_CONF`, else the repository's (editable install)."""
    env = os.environ.get("EFFGRASP_CONF")
    if env:
        return Path(env).resolve()
    return Path(__file__).resolve().parents[3] / "conf"


CONF_DIR = conf_dir()


def project_fallback(path: Path, base: Path | None = None) -> Path:
    """A relative `path` (under `base`, default the current folder) or, where nothing is
    there, the project's file of that name: the configs' defaults such as
    `checkpoints/synthetic_small.ckpt` are relative to the project, and a command run
    from another folder should still find them.

    Returns:
        The path to use (unchanged when absolute, present, or absent from the project too).
    """
    here = path if base is None or path.is_absolute() else base / path
    shipped = CONF_DIR.parent / path
    if not path.is_absolute() and not here.exists() and shipped.is_file():
        return shipped
    return here


def _state_dim(rotation: str) -> int:
    if rotation not in ("state", "object"):
        raise ConfigError(f"data.rotation must be 'state' or 'object', got {rotation!r}")
    return 33 if rotation == "state" else 27


def _launch_dir() -> str:
    """The directory effgrasp-* was started in.

    Hydra's `${hydra:runtime.cwd}` says the same, but only once a job runs: a multirun
    resolves `hydra.sweep.dir` before that, where the interpolation fails.
    """
    from hydra.core.hydra_config import HydraConfig

    if HydraConfig.initialized():  # a job with hydra.job.chdir=true has moved since
        return str(HydraConfig.get().runtime.cwd)
    return os.getcwd()


def register_resolvers() -> None:
    """`${state_dim:${data.rotation}}` -> 33 or 27, `${launch_dir:}` -> where the command
    was started (idempotent)."""
    if not OmegaConf.has_resolver("state_dim"):
        OmegaConf.register_new_resolver("state_dim", _state_dim)
    if not OmegaConf.has_resolver("launch_dir"):
        OmegaConf.register_new_resolver("launch_dir", _launch_dir)


register_resolvers()


#: Overrides that do not tell runs apart when `ckpt_path=last` looks for a sweep job's
#: own run: where to write and how long to train (raised to train further).
_RESUME_NEUTRAL = ("ckpt_path", "hydra.", "hydra/", "paths.", "trainer.max_epochs", "trainer.max_steps")


def run_identity(overrides: list[str]) -> tuple[str, ...]:
    """The overrides of a run that say which run it is (sorted), for matching a sweep job
    to its earlier run; `+key=v` and `key=v` count alike."""
    kept = (o.lstrip("+~") for o in overrides)
    return tuple(sorted(o for o in kept if not o.startswith(_RESUME_NEUTRAL)))


def chosen_run_dir(run_dir: str | Path, log_dir: str | Path, task_name: str) -> bool:
    """Whether Hydra runs this job in a directory the user chose (hydra.run.dir) outside
    `log_dir/task_name`, where the defaults put every run. Called without Hydra (tests, the
    Python API), the caller chose `paths.output_dir` and `paths.log_dir` apart: False."""
    from hydra.core.hydra_config import HydraConfig

    task_logs = (Path(log_dir) / task_name).resolve()
    return HydraConfig.initialized() and not Path(run_dir).resolve().is_relative_to(task_logs)


def find_last_checkpoint(log_dir: str | Path, task_name: str, overrides: list[str] | None = None,
                         run_dir: str | Path | None = None, ckpt_dir: str | Path | None = None,
                         chosen: bool | None = None) -> Path:
    """What `ckpt_path=last` resumes: the newest `last.ckpt` under `log_dir/task_name` (runs
    and multiruns), or a single run's own.

    Args:
        log_dir, task_name: where the task's runs are.
        overrides: a sweep job's command-line overrides. Then only runs made with the same
            overrides (`run_identity`: paths, `ckpt_path` and the trainer's max epochs or
            steps aside) count, so each job resumes its own run, not the newest of another.
        run_dir: a single run's directory: its own last.ckpt (in `ckpt_dir`, default
            `run_dir/checkpoints`) where it has one, so that the same command again goes
            on in place.
        chosen: `run_dir` is one the user chose outside `log_dir/task_name` (default:
            `chosen_run_dir`); then only its own counts: the task's newest is another run.

    Raises:
        FileNotFoundError: none exists (the message says where it looked).
    """
    base = Path(log_dir) / task_name
    if run_dir is not None:
        own = Path(ckpt_dir or Path(run_dir) / "checkpoints") / "last.ckpt"
        if own.is_file():
            return own
        if chosen_run_dir(run_dir, log_dir, task_name) if chosen is None else chosen:
            raise FileNotFoundError(f"ckpt_path=last: no last.ckpt in this run's directory (looked for {own}; a "
                                    f"hydra.run.dir outside {base} resumes only its own); pass ckpt_path=<file> "
                                    f"to resume another run")
    found = sorted(base.glob("**/last.ckpt"), key=lambda p: p.stat().st_mtime)
    if overrides is not None:
        want = run_identity(overrides)

        def same_run(ckpt: Path) -> bool:
            saved = ckpt.parent.parent / ".hydra" / "overrides.yaml"  # <run>/checkpoints/last.ckpt
            return saved.is_file() and run_identity([str(o) for o in OmegaConf.load(saved)]) == want

        found = [p for p in found if same_run(p)]
        if not found:
            raise FileNotFoundError(f"ckpt_path=last: no last.ckpt under {base} from a run with this job's "
                                    f"overrides ({' '.join(want) or 'none'}); give a path for this job")
    if not found:
        raise FileNotFoundError(f"ckpt_path=last: no last.ckpt under {base}; train first or give a path")
    return found[-1]


# ---------------------------------------------------------------- refused runs' directories
#: What this process knows of its run directory: when it started (anything older in the
#: directory was not made by it), the run directories its command line names that existed
#: before Hydra ran ("?": one it cannot tell, e.g. an interpolation), and what the job's
#: directory held when the job started.
_launch: dict = {"time": time.time(), "named_existing": set(), "job_start": None}
_HYDRA_FILES = frozenset({"config.yaml", "hydra.yaml", "overrides.yaml"})
#: File times come from the kernel's coarse clock, 2-5 ms behind `time.time()` here (a file
#: made right after the launch was dated before it: a CI run failed on that), and some
#: filesystems keep whole seconds; a folder this much older than the launch still counts.
_CLOCK_SLACK_S = 2.0


def note_launch(argv: list[str]) -> None:
    """Record, before Hydra makes the run directory, the time and whether a run directory
    that `argv` names (`hydra.run.dir=...`) exists already: such a directory is the user's
    and is never removed."""
    _launch["time"] = time.time()
    named = set()
    for arg in argv:
        key, sep, value = arg.lstrip("+~").partition("=")
        if key != "hydra.run.dir" or not sep:
            continue
        value = value.strip("'\"")
        if "$" in value:
            named.add("?")
        elif Path(value).expanduser().exists():
            named.add(str(Path(value).expanduser().resolve()))
    _launch["named_existing"] = named


def note_job_start(run_dir: str | Path, log_name: str) -> None:
    """Record at the start of a Hydra job whether its directory holds only what Hydra has
    just made for it (`.hydra/` and an empty `log_name`); a log with lines in it already
    is an earlier run's."""
    run_dir = Path(run_dir)
    log = run_dir / log_name
    empty_log = not log.exists() or log.stat().st_size == 0
    _launch["job_start"] = (str(run_dir.resolve()), empty_log and _holds_only_hydra_files(run_dir, log_name))


def _holds_only_hydra_files(run_dir: Path, log_name: str) -> bool:
    """Whether `run_dir` holds nothing but `.hydra/` (its three files), `log_name` and empty
    folders, all changed since this process started (a folder's time changes when an entry
    is made in it, so an older one held them before)."""
    started = _launch["time"] - _CLOCK_SLACK_S
    try:
        entries = list(run_dir.iterdir())
        hydra = run_dir / ".hydra"
        hydra_entries = list(hydra.iterdir()) if hydra.is_dir() else []
        if any(p.name not in _HYDRA_FILES or not p.is_file() for p in hydra_entries):
            return False
        for entry in entries:
            if entry.name in (".hydra", log_name) or (entry.is_dir() and not any(entry.iterdir())):
                continue
            return False
        return all(p.stat().st_mtime >= started for p in [run_dir, *entries, *hydra_entries])
    except OSError:
        return False


def remove_refused_run_dir(run_dir: str | Path, log_name: str) -> bool:
    """Remove the run directory Hydra made for a run refused before it wrote anything, so
    that a refusal leaves no directory of `.hydra/` and a one-line log behind.

    Only a directory certainly this invocation's goes: it held nothing but Hydra's files
    when the job started (`note_job_start`), its command line did not name it as an
    existing directory (`note_launch`), and it holds nothing else now, all made after the
    process started. The job's log handlers are closed first.

    Returns:
        Whether it was removed.
    """
    run_dir = Path(run_dir)
    where = str(run_dir.resolve())
    start = _launch["job_start"]
    named = _launch["named_existing"]
    if start != (where, True) or "?" in named or where in named:
        return False
    if not _holds_only_hydra_files(run_dir, log_name):
        return False
    root = logging.getLogger()
    for handler in list(root.handlers):
        # A handler left open would write into (or recreate) the removed folder.
        if isinstance(handler, logging.FileHandler) and Path(handler.baseFilename).resolve().parent == Path(where):
            root.removeHandler(handler)
            handler.close()
    shutil.rmtree(run_dir, ignore_errors=True)
    return not run_dir.exists()


def log_to_job_file(message: str, level: int = logging.ERROR) -> None:
    """Write `message` into the job's log file(s) only: the console has it already (one line
    on stderr), and the root logger's console handler would print it a second time."""
    record = logging.LogRecord("effgrasp", level, __file__, 0, message, None, None)
    for handler in logging.getLogger().handlers:
        if isinstance(handler, logging.FileHandler):
            handler.handle(record)


def end_failed_sweep_job(prog: str, exc: BaseException, run_dir: str | Path, log_name: str) -> None:
    """End a sweep job that raised something other than a user error (a bug): its traceback
    goes into the job's log (and the console), and it becomes a `failed:` row of the sweep's
    table (`end_job`), so the other jobs still run and the summary is still written."""
    from .errors import one_line
    from .sweep import end_job

    logging.getLogger(__name__).exception(f"{prog}: this sweep job raised")
    log = Path(run_dir) / log_name
    end_job(prog, f"{type(exc).__name__}: {one_line(exc)} (traceback in {log})", run_dir, bug=True)


def end_refused_job(prog: str, exc: BaseException, run_dir: str | Path, log_name: str) -> None:
    """End a Hydra job refused on a user error: the refusal goes into the job's log; a single
    run's directory is removed where it holds nothing but Hydra's files
    (`remove_refused_run_dir`); then `end_job` (one line on stderr; exit 2, or in a sweep a
    `failed:` row and the next job)."""
    from .errors import one_line
    from .sweep import end_job, in_multirun

    log_to_job_file(f"{prog}: error: {one_line(exc)}")
    if not in_multirun():
        remove_refused_run_dir(run_dir, log_name)
    end_job(prog, exc, run_dir)
