"""Disk I/O of a run folder (with `run` and `plot`, the only modules touching disk).

A run folder holds:
  config.json    the resolved Config (and derived schedule figures)
  metrics.jsonl  one line per seed per evaluation (metrics.process<k>.jsonl multi-host)
  tb/            TensorBoard scalars per seed
  wandb/         Weights & Biases' local files, wandb_id.txt its run id (wandb=true only)
  checkpoint_last_finite/  the last checkpoint before a seed went non-finite (if one did)
  checkpoint/    the whole train state (orbax) and the host loop's progress.json
  summary.json   per-seed max / final returns, Table 1 statistic, timings

Each format has one writer and one reader here, which run, plot, render, compare and
the experiments use:

  config.json     write_config / read_config
  metrics*.jsonl  MetricsWriter / read_metrics (every process's file; a cut last line
                  is skipped; strict JSON: a non-finite value is written null and read
                  back as NaN)
  eval curves     the metrics rows by env step: eval_table (pure), read_evals,
                  read_curves
  summary.json    write_summary / read_summary (strict JSON as well: a seed's
                  non-finite return is written null and read back as NaN)
  checkpoint/     save_checkpoint / load_checkpoint (the whole state),
                  load_checkpoint_part (one subtree as host arrays, e.g. the actor),
                  load_actors (a run's or a group algorithm's actors)

Bad input (a missing file, unreadable JSON, a checkpoint that does not fit) raises
RunFolderError with a one-line message.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np

CONFIG, SUMMARY, CHECKPOINT = "config.json", "summary.json", "checkpoint"
METRICS_GLOB = "metrics*.jsonl"

# One NaN object, as json's own for a bare NaN: rows read twice compare equal
# (Python's == on containers takes the same object as equal, NaN or not).
_NAN = float("nan")


class RunFolderError(ValueError):
    """A run folder's file is missing, unreadable or does not fit (one line)."""


def folder_taken(path: Path) -> bool:
    """A run never writes into an existing non-empty folder (or over a file)."""
    return path.exists() and (not path.is_dir() or any(path.iterdir()))


def claim_folder(folder: Path) -> bool:
    """Take the existing `folder` for a new run in one step that two runs started
    at once cannot both pass: an exclusive create of its config.json (written in
    full later). False if another run took it first or it holds anything else;
    OSError if nothing can be made in it."""
    mark = Path(folder) / "config.json"
    try:
        os.close(os.open(mark, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
    except FileExistsError:
        return False
    if any(p.name != mark.name for p in Path(folder).iterdir()):
        mark.unlink()
        return False
    return True


_HELD: dict[str, int] = {}  # folder -> the descriptor whose lock this process holds


def hold_folder(folder) -> bool:
    """Take an exclusive lock on the run folder itself (flock of the directory, no
    file added), held until this process ends, however it ends. False if another
    process holds it (a run or resume of that folder going on). Where the
    filesystem cannot lock a folder (NFS emulates flock with locks a read-only
    descriptor cannot take), True: the check is skipped. Within one process (calls
    of run.main side by side) nothing is refused."""
    import errno
    import fcntl

    key = str(Path(folder).resolve())
    if key in _HELD:
        return True
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as e:
        os.close(fd)
        return e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN)
    _HELD[key] = fd
    return True


def folders_held() -> set[str]:
    """The folders whose locks this process holds (hold_folder)."""
    return set(_HELD)


def let_folders_go(keep=()) -> None:
    """Release the locks hold_folder took, but those of the folders in `keep`
    (folders_held() before a call: a concurrent call's stay taken)."""
    for key in [k for k in _HELD if k not in keep]:
        os.close(_HELD.pop(key))


def file_digest(path) -> str:
    """The sha256 of a file's bytes, in hex."""
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def first_line(e: BaseException) -> str:
    """An exception's message cut to its first line (for a one-line error)."""
    return (str(e).strip().splitlines() or [type(e).__name__])[0]


def write_json(path: Path, obj, **kw) -> None:
    """`obj` as strict JSON (dumps, `kw` to it), replacing `path` in one step."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(dumps(obj, **kw) + "\n")
    os.replace(tmp, path)


def check_writable(folder: Path) -> None:
    """Raise OSError unless a file can be made in `folder` (an existing folder):
    a read-only one fails here, before the work whose results it would hold."""
    probe = Path(folder) / f".jbtd3-write-check-{os.getpid()}"
    probe.write_bytes(b"")
    probe.unlink()


def out_file_problem(path: str, suffix: str, force: bool = False, beside=()) -> str:
    """"" if `path` can take a script's --out file: it ends in `suffix`, is not a
    folder, its folder exists and is writable, and neither it nor a file it
    brings beside it (`beside`: other suffixes, e.g. ".md") exists unless
    `force`; else the reason, as an error line's tail. Asked before the work
    whose results the file holds."""
    where = Path(os.path.abspath(path))
    if not path.endswith(suffix) or where.is_dir() or not where.parent.is_dir():
        return f"--out {path!r}: expected a {suffix} file in an existing folder"
    folders = [where.with_suffix(b).name for b in beside if where.with_suffix(b).is_dir()]
    if folders:  # (--force replaces a file, never a folder)
        return f"--out {path!r}: {folders[0]} beside it is a folder, not a file"
    taken = [q for q in (where, *(where.with_suffix(b) for b in beside)) if q.exists()]
    if taken and not force:
        what = "" if taken[0] == where else f": {taken[0].name} beside it"
        return f"--out {path!r}{what} exists (use --force to replace it)"
    try:
        check_writable(where.parent)
    except OSError as e:
        return f"--out {path!r}: cannot write there ({e.strerror or e})"
    return ""


def cgroup_memory_max() -> int | None:
    """This process's cgroup v2 memory limit in bytes, None where there is none
    ("max", or not Linux)."""
    try:
        return int(Path("/sys/fs/cgroup/memory.max").read_text())
    except (OSError, ValueError):
        return None


def make_output_folder(folder: Path) -> None:
    """Make `folder` (and its parents) if needed and check_writable it: OSError
    if it cannot hold results, raised before the work that would make them."""
    Path(folder).mkdir(parents=True, exist_ok=True)
    check_writable(folder)


def dumps(obj, indent: int | None = 2) -> str:
    """obj as strict JSON text (what every JSON file of the project is): JSON has no
    NaN or infinity, so they are written null (see strict)."""
    return json.dumps(strict(obj), indent=indent, allow_nan=False)


def strict(obj):
    """obj with numpy scalars and arrays as Python numbers and lists, and NaN and
    infinities as None (null: diverged, or not measured)."""
    if isinstance(obj, dict):
        return {k: strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return strict(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    return None if isinstance(obj, float) and not np.isfinite(obj) else obj


def config_record(cfg) -> dict:
    rec = dataclasses.asdict(cfg)
    rec["derived"] = {
        "steps_per_iter": cfg.steps_per_iter,
        "iters_per_chunk": cfg.iters_per_chunk,
        "env_steps_per_chunk": cfg.env_steps_per_chunk,
        "num_chunks": cfg.num_chunks,
        "total_env_steps_per_seed": cfg.eval_steps[-1],
        "warmup_iters": cfg.warmup_iters,
        "beta_window_rows": cfg.beta_window_rows,
    }
    return rec


def write_config(folder: Path, cfg, **extra) -> None:
    """<folder>/config.json: the resolved Config and its derived schedule (and
    `extra` keys, e.g. an extended run's `extended_from`)."""
    write_json(Path(folder) / CONFIG, {**config_record(cfg), **extra})


def read_config(folder) -> dict:
    """The record written by write_config (config.from_record makes a Config of it)."""
    return _read_object(Path(folder) / CONFIG, "not a run folder")


def task_differences(records: list[dict]) -> dict[str, str]:
    """What makes runs (their config.json records) tasks of their own beyond the
    env name, as {what: "a vs b"}: the episode length (returns sum over another
    horizon) and the physics (physics= or the MJX solver settings recorded).
    {} if they agree or a record lacks the field."""
    out = {}
    lengths = [str(r.get("episode_length")) for r in records]
    if len(set(lengths)) > 1 and all("episode_length" in r for r in records):
        out["episode_length"] = " vs ".join(lengths)
    names = [str(r.get("physics")) for r in records]
    solvers = [r.get("solver") for r in records]
    if not any(solvers):  # physics= means nothing but for an MJX env
        return out
    if len(set(names)) > 1 and all("physics" in r for r in records):
        out["physics"] = " vs ".join(names)
    elif all(solvers) and len({dumps(x) for x in solvers}) > 1:
        out["physics"] = f"{names[0]}, with the MJX solver settings of two versions"
    return out


def write_summary(folder: Path, summary: dict) -> None:
    write_json(Path(folder) / SUMMARY, summary)


def has_summary(folder) -> bool:
    return (Path(folder) / SUMMARY).is_file()


def read_summary(folder) -> dict:
    """<folder>/summary.json as written by write_summary, a null read back as NaN
    (every null a summary holds is a non-finite number, at the top or in a list)."""
    return _nan_for_null(_read_object(Path(folder) / SUMMARY,
                                      "no summary (the run has not ended)"))


def summary_if_readable(folder) -> dict | None:
    """read_summary, or None where there is none or it cannot be read (one being
    written): for the tools that read a run that may still train."""
    try:
        return read_summary(folder) if has_summary(folder) else None
    except RunFolderError:
        return None


def diverged_seeds(summary: dict) -> dict[int, int]:
    """A summary's non_finite_seeds as {seed: env step it was found non-finite by}
    (a key that is not a seed index is skipped; a step that is not a number: 0)."""
    flagged = summary.get("non_finite_seeds")
    out = {}
    for k, t in (flagged.items() if isinstance(flagged, dict) else ()):
        if not str(k).isdigit():
            continue
        out[int(k)] = int(t) if finite_number(t) else 0
    return out


def _read_object(path: Path, missing: str) -> dict:
    if not path.parent.is_dir():
        what = "a file, not a folder" if path.parent.exists() else "no such folder"
        raise RunFolderError(f"{str(path.parent)!r}: not a run folder ({what})")
    if not path.is_file():
        raise RunFolderError(f"{str(path.parent)!r}: {missing} (no {path.name})")
    try:
        obj = read_json(path)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise RunFolderError(f"{path}: unreadable ({' '.join(str(e).split())})") from None
    if not isinstance(obj, dict):
        raise RunFolderError(f"{path}: not a JSON object")
    return obj


class MetricsWriter:
    """Appends metrics rows as JSON lines, and optionally TensorBoard scalars
    (`tb/seed<k>/<metric>` against env step); flushed after every chunk. A row
    whose (seed, env_step) the file already holds is not written again (a resumed
    run repeats the calls after its checkpoint), and a last line cut by an
    interrupted write is removed before anything is appended (one cut just before
    its newline is whole, read as a row, and kept)."""

    def __init__(self, folder: Path, process: int | None = None, tensorboard: bool = False):
        name = "metrics.jsonl" if process is None else f"metrics.process{process}.jsonl"
        path = Path(folder) / name
        self.seen = set()
        if path.is_file():
            with open(path, "rb+") as f:
                data = f.read()
                self.seen = {(r["seed"], r["env_step"]) for r in parse_metrics(data, path)}
                if data and not data.endswith(b"\n"):
                    if _parses(data[data.rfind(b"\n") + 1:]):
                        f.write(b"\n")  # cut just before its newline: the row is whole
                    else:
                        f.truncate(data.rfind(b"\n") + 1)
        self.file = open(path, "a")
        self.tb = None
        if tensorboard:
            from tensorboardX import SummaryWriter

            self.tb = SummaryWriter(str(folder / "tb"))

    def write(self, rows: list[dict]) -> None:
        for row in rows:
            if (row["seed"], row["env_step"]) in self.seen:
                continue
            self.seen.add((row["seed"], row["env_step"]))
            self.file.write(dumps(row, indent=None) + "\n")
            if self.tb is not None:
                for k, v in scalars([row]).items():
                    self.tb.add_scalar(k, v, row["env_step"])
        self.file.flush()
        if self.tb is not None:
            self.tb.flush()

    def close(self) -> None:
        self.file.close()
        if self.tb is not None:
            self.tb.close()


def scalars(rows: list[dict]) -> dict[str, float]:
    """The finite metrics of metrics rows as `seed<k>/<metric>` scalars (what
    TensorBoard and W&B get; NaN marks 'not measured this chunk')."""
    return {f"seed{row['seed']}/{k}": v for row in rows for k, v in row.items()
            if k not in ("seed", "env_step") and np.isfinite(v)}


WANDB_MISSING = "wandb=true needs the wandb package (pip install wandb)"


def import_wandb():
    """The wandb module, imported only when asked for; ImportError if absent."""
    import wandb

    return wandb


class WandbSink:
    """Weights & Biases: the config at init, one `log` per evaluation step with
    the same scalars as TensorBoard (step = env steps per seed), the summary's
    headline numbers at `finish`. Its files go to <folder>/wandb; the run id is
    kept in <folder>/wandb_id.txt so a resumed run continues the same W&B run."""

    def __init__(self, folder: Path, cfg, name: str = ""):
        wandb = import_wandb()
        id_file = folder / "wandb_id.txt"
        run_id = id_file.read_text().strip() if id_file.is_file() else None
        (folder / "wandb").mkdir(exist_ok=True)
        self.run = wandb.init(
            project=cfg.wandb_project, entity=cfg.wandb_entity or None,
            name=cfg.wandb_name or name or folder.name, config=config_record(cfg),
            dir=str(folder), id=run_id, resume="allow" if run_id else None,
        )
        if run_id is None and getattr(self.run, "id", None):
            id_file.write_text(f"{self.run.id}\n")

    def log(self, rows: list[dict]) -> None:
        """Rows of one evaluation step (any seeds)."""
        if rows:
            self.run.log(scalars(rows), step=int(rows[0]["env_step"]))

    def finish(self, summary: dict | None = None, exit_code: int | None = None) -> None:
        if summary:
            self.run.summary.update({k: v for k, v in summary.items()
                                     if isinstance(v, (int, float)) and not isinstance(v, bool)
                                     and np.isfinite(v)})
        self.run.finish(exit_code=exit_code)


def use_compile_cache(spec: str) -> str | None:
    """Point JAX's persistent compilation cache at the folder `compile_cache=spec`
    names (auto: $JAX_COMPILATION_CACHE_DIR, else ~/.cache/jbtd3/xla; off: none),
    creating it; returns the folder or None. Raises OSError if it cannot be made (the
    callers go on without a cache for auto, and refuse an explicit folder)."""
    import jax

    if spec == "off":
        return None
    path = (os.environ.get("JAX_COMPILATION_CACHE_DIR") if spec == "auto" else spec) or \
        os.path.join(os.path.expanduser("~"), ".cache", "jbtd3", "xla")
    Path(path).mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", path)
    return path


def read_json(path) -> dict:
    with open(path) as f:
        return json.load(f)


def save_checkpoint(folder: Path, state, progress: dict) -> None:
    """The whole (vmapped, possibly sharded) train state with orbax, plus the
    host loop's progress, replacing the previous checkpoint only once complete."""
    import shutil

    import orbax.checkpoint as ocp

    final, tmp, old = (folder / n for n in ("checkpoint", "checkpoint.tmp", "checkpoint.old"))
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    ckpt = ocp.StandardCheckpointer()
    ckpt.save((tmp / "state").absolute(), _storable(state))
    ckpt.wait_until_finished()
    write_json(tmp / "progress.json", progress)
    shutil.rmtree(old, ignore_errors=True)  # (one left by a kill during the removal below)
    if final.exists():
        final.rename(old)
    tmp.rename(final)  # a kill just before: recover_checkpoint puts tmp in place
    shutil.rmtree(old, ignore_errors=True)


def checkpoint_recoverable(folder) -> bool:
    """Whether recover_checkpoint would put a checkpoint in place: no checkpoint/,
    a checkpoint.old, and a complete checkpoint.tmp (its progress.json and state)."""
    folder = Path(folder)
    tmp = folder / "checkpoint.tmp"
    return (not (folder / "checkpoint").exists() and (folder / "checkpoint.old").is_dir()
            and (tmp / "progress.json").is_file() and (tmp / "state").is_dir())


def recover_checkpoint(folder) -> bool:
    """After a kill between save_checkpoint's two renames (the checkpoint moved to
    checkpoint.old, the complete checkpoint.tmp not yet in its place), put
    checkpoint.tmp in place, under the folder's lock (hold_folder; a process that
    holds it is left alone). True if it did."""
    import shutil

    folder = Path(folder)
    final, tmp, old = (folder / n for n in ("checkpoint", "checkpoint.tmp", "checkpoint.old"))
    if not checkpoint_recoverable(folder):
        return False
    key = str(folder.resolve())
    mine = key in _HELD
    if not hold_folder(folder):
        return False
    try:
        if final.exists():
            return False
        tmp.rename(final)
        shutil.rmtree(old, ignore_errors=True)
        return True
    finally:
        if not mine and key in _HELD:  # (the run takes the lock itself later)
            os.close(_HELD.pop(key))


def keep_last_finite(folder: Path) -> Path | None:
    """Copy the latest checkpoint (written before any seed went non-finite) aside,
    once; returns its path, or None if there is none."""
    import shutil

    src, dst = folder / "checkpoint", folder / "checkpoint_last_finite"
    if not src.is_dir():
        return None
    if not dst.exists():
        shutil.copytree(src, dst)
    return dst


def checkpoint_home(folder) -> tuple[Path, int]:
    """(the folder holding `folder`'s checkpoint, the index of its seed 0 among the
    checkpoint's members): the run folder itself and 0, or for an algorithm of a
    group run (`algo=btd3,td3`: <out>/<algo>, config "group") the group folder and
    the algorithm's place x seeds (members are algorithm-major)."""
    folder = Path(folder)
    try:
        rec = read_config(folder)
    except RunFolderError:
        return folder, 0
    group = rec.get("group") or []
    if folder.name in group and not has_checkpoint(folder) and has_checkpoint(folder.parent):
        return folder.parent, group.index(folder.name) * int(rec["seeds"])
    return folder, 0


def group_folder_hint(folder) -> str | None:
    """For the own folder of a group run (<out> of `algo=btd3,td3`: config "group",
    no metrics of its own), the one-line hint to name one of its algorithms' folders;
    else None."""
    folder = Path(folder)
    try:
        group = read_config(folder).get("group") or []
    except RunFolderError:
        return None
    if group and (folder / group[0] / CONFIG).is_file():
        return (f"{str(folder)!r} holds a group run ({', '.join(group)}): name one of its "
                f"algorithms, e.g. {str(folder / group[0])!r}")
    return None


def has_checkpoint(folder, name: str = CHECKPOINT) -> bool:
    """Whether <folder>/<name> holds a train state written by save_checkpoint."""
    return (Path(folder) / name / "state").is_dir()


def read_progress(folder: Path, name: str = CHECKPOINT) -> dict:
    """The host loop's progress.json of checkpoint <folder>/<name> (RunFolderError
    if it is missing or damaged: a field of the wrong type included): readable
    without building any program."""
    path = Path(folder) / name / "progress.json"
    progress = _read_object(path, "an incomplete or damaged checkpoint")
    problem = _progress_problem(progress)
    if problem:
        raise RunFolderError(f"{path}: {problem} (a damaged checkpoint)")
    return progress


def _progress_problem(p: dict) -> str:
    """What is wrong with a progress record's fields, or ""."""
    def count(x):
        return isinstance(x, int) and not isinstance(x, bool) and x >= 0

    def number(x):
        return isinstance(x, (int, float)) and not isinstance(x, bool)

    if not count(p.get("next_call")):
        return f"next_call={p.get('next_call')!r} is not a call index"
    if not isinstance(p.get("pending", {}), dict):
        return "pending is not a mapping of evaluations"
    bad = p.get("bad_seeds", {})
    if not isinstance(bad, dict) or not all(k.isdigit() and count(v) for k, v in bad.items()):
        return f"bad_seeds={bad!r} is not a mapping of seeds to env steps"
    for key in ("train_faults", "probe_faults"):
        faults = p.get(key, {})
        if not isinstance(faults, dict) or not all(k.isdigit() and count(v)
                                                   for k, v in faults.items()):
            return f"{key}={faults!r} is not a mapping of seeds to env steps"
    for key in ("call_s", "compile_s"):
        value = p.get(key, [])
        if not isinstance(value, list) or not all(map(number, value)):
            return f"{key} is not a list of seconds"
    return ""


def load_checkpoint(folder: Path, like_state, name: str = CHECKPOINT) -> tuple[object, dict]:
    """Restore <folder>/<name> (e.g. checkpoint_last_finite) onto the structure,
    shapes and shardings of `like_state`."""
    import jax
    import orbax.checkpoint as ocp

    progress = read_progress(folder, name)
    # the metrics rows of evaluations not yet written: strict JSON too, null read as NaN
    try:
        if "pending" in progress:
            progress["pending"] = {k: [_nan_for_null(r) for r in rows]
                                   for k, rows in progress["pending"].items()}
    except (AttributeError, TypeError):
        raise RunFolderError(f"{folder / name / 'progress.json'}: its pending evaluations "
                             "are not rows (a damaged checkpoint)") from None
    like = _storable(like_state)
    abstract = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, like)
    checkpointer = ocp.StandardCheckpointer()
    _quiet_closed_loop()
    try:
        stored = checkpointer.restore((folder / name / "state").absolute(), abstract)
    except Exception as e:  # orbax / tensorstore: another layout, missing or unreadable files
        first = first_line(e)[:200]
        why = ("does not fit this program (written by another jbtd3 version, or for another "
               "device count) or is damaged" if isinstance(e, (ValueError, KeyError, TypeError))
               else "cannot be read (damaged or incomplete checkpoint)")
        raise RunFolderError(f"{folder / name}: its train state {why}: {first}") from None
    finally:
        checkpointer.close()
    leaves, treedef = jax.tree_util.tree_flatten(like_state)
    leaves = [stored.get(str(i), x) for i, x in enumerate(leaves)]
    return jax.tree_util.tree_unflatten(treedef, leaves), progress


def _quiet_closed_loop() -> None:
    """When a restore fails, tensorstore's pending reads report into orbax's closed
    asyncio loop from other threads ('Event loop is closed', unraisable exceptions,
    from then until exit): those, and only those, are not printed beside the
    one-line error. Installed before the restore (the threads start reporting
    before the error reaches the caller); once per process."""
    previous = sys.unraisablehook
    if getattr(previous, "jbtd3_quiet", False):
        return

    def hook(unraisable):
        if not (isinstance(unraisable.exc_value, RuntimeError)
                and "Event loop is closed" in str(unraisable.exc_value)):
            previous(unraisable)

    hook.jbtd3_quiet = True
    sys.unraisablehook = hook


def _storable(state) -> dict:
    """The state's leaves by flat index, without the zero-size ones (MJX states
    hold some; orbax refuses to save them, and they carry no data)."""
    import jax

    leaves = jax.tree_util.tree_leaves(state)
    return {str(i): x for i, x in enumerate(leaves) if x.size > 0}


def metrics_files(folder) -> list[Path]:
    """metrics.jsonl, or metrics.process<k>.jsonl of a multi-host run, sorted."""
    return sorted(Path(folder).glob(METRICS_GLOB))


def read_metrics(folder) -> list[dict]:
    """Every row of the folder's metrics*.jsonl files (none: an empty list)."""
    return [row for path in metrics_files(folder) for row in read_metrics_file(path)]


def read_metrics_file(path) -> list[dict]:
    """The rows of one metrics file. Only its last line may be cut by an
    interrupted write: it is skipped; any other bad line, or a row without
    seed and env_step, raises RunFolderError."""
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as e:
        raise RunFolderError(f"{str(path)!r}: unreadable ({e})") from None
    return parse_metrics(data, path)


def parse_metrics(data: bytes, path) -> list[dict]:
    """read_metrics_file's rows of a metrics file's bytes (path: for the messages)."""
    try:
        lines = data.decode().splitlines()
    except UnicodeDecodeError as e:
        raise RunFolderError(f"{str(path)!r}: unreadable ({e})") from None
    last = max((i for i, x in enumerate(lines) if x.strip()), default=-1)
    rows = []
    for i, line in enumerate(lines):  # i + 1: the file's line number
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            if i == last:  # a last line cut by an interrupted write
                break
            raise RunFolderError(f"{str(path)!r} line {i + 1} is not JSON") from None
        if not isinstance(row, dict) or "seed" not in row or "env_step" not in row:
            raise RunFolderError(f"{str(path)!r}: a row lacks seed or env_step")
        bad = _not_numeric(row)
        if bad:
            raise RunFolderError(f"{str(path)!r} line {i + 1}: {bad}")
        rows.append(_nan_for_null(row))
    return rows


def _parses(line: bytes) -> bool:
    try:
        json.loads(line)
    except ValueError:
        return False
    return True


def _not_numeric(row: dict) -> str:
    """Why a metrics row's values are not what MetricsWriter writes (seed and
    env_step integers, the rest numbers, null or lists of them), or ''."""
    def number(x, integer=False):
        return (isinstance(x, int) if integer else isinstance(x, (int, float))) and \
            not isinstance(x, bool)
    for k in ("seed", "env_step"):
        if not number(row[k], integer=True):
            return f"{k}={row[k]!r} is not an integer"
    for k, v in row.items():
        items = v if isinstance(v, list) else [v]
        if not all(x is None or number(x) for x in items):
            return f"{k}={v!r} is not a number"
    return ""


def _nan_for_null(record: dict) -> dict:
    """A record (a metrics row, a summary) as read back: the nulls strict JSON wrote
    for NaN are NaN, at the top or in a list."""
    return {k: [_NAN if x is None else x for x in v] if isinstance(v, list)
            else _NAN if v is None else v for k, v in record.items()}


class Evals(NamedTuple):
    """Metrics rows by seed and env step: steps [E] (those every seed reached),
    seeds [S], metrics {key: [S, E] float64} (NaN where a row lacks the key), last
    [S]: each seed's last env step (-1 for a seed without rows)."""

    steps: np.ndarray
    seeds: np.ndarray
    metrics: dict
    last: np.ndarray = np.zeros(0, dtype=np.int64)


def eval_table(rows: list[dict], seeds: int | None = None) -> Evals:
    """Group metrics rows by (seed, env step); a later row for the same pair
    replaces an earlier one (a resumed run may write a step again). `seeds`:
    the seeds 0..seeds-1 (rows of other seeds are ignored), or None: the seeds
    present. Keeps the env steps that every one of those seeds has."""
    by_seed: dict[int, dict[int, dict]] = {}
    for r in rows:
        by_seed.setdefault(int(r["seed"]), {})[int(r["env_step"])] = r
    ids = sorted(by_seed) if seeds is None else list(range(seeds))
    have = [set(by_seed.get(s, {})) for s in ids]
    steps = sorted(set.intersection(*have)) if have else []
    used = [r for s in ids for r in by_seed.get(s, {}).values()]
    keys = sorted({k for r in used for k in r} - {"seed", "env_step"})
    metrics = {k: np.array([[_num(by_seed[s][t].get(k)) for t in steps] for s in ids],
                           dtype=np.float64).reshape(len(ids), len(steps))
               for k in keys}
    last = np.array([max(by_seed.get(s, {}), default=-1) for s in ids], dtype=np.int64)
    return Evals(np.array(steps, dtype=np.int64), np.array(ids, dtype=np.int64), metrics, last)


def seeds_cut_short(ev: Evals) -> str:
    """A note's text where some seeds' rows end before the others' (the curves are
    cut at the last env step every seed reached), else "". Seeds without rows are
    left to the caller."""
    top = int(ev.last.max()) if len(ev.last) else -1
    short = [(int(s), int(t)) for s, t in zip(ev.seeds, ev.last) if 0 <= t < top]
    if not short:
        return ""
    names = ", ".join(f"seed {s} at {t:,}" for s, t in short[:4]) + ", ..." * (len(short) > 4)
    cut = int(ev.steps[-1]) if len(ev.steps) else 0
    return (f"{len(short)} of {len(ev.seeds)} seeds end{'s' * (len(short) == 1)} early "
            f"({names}; the others at "
            f"{top:,}): the curves stop at env step {cut:,}, the last that every seed reached")


def _num(x) -> float:
    return float("nan") if x is None else float(x)


def config_seeds(config: dict) -> int | None:
    """config.json's `seeds` where it is an integer, else None."""
    n = config.get("seeds")
    return n if isinstance(n, int) and not isinstance(n, bool) else None


def config_seed_rows(rows: list[dict], config: dict) -> tuple[list[dict], list[int]]:
    """The rows of the seeds config.json counts (0..seeds-1) and the seed ids of the
    others, sorted (metrics files joined from another run); a config without an integer
    `seeds` keeps every row."""
    n = config_seeds(config)
    if n is None:
        return rows, []
    extra = sorted({int(r["seed"]) for r in rows if not 0 <= int(r["seed"]) < n})
    return [r for r in rows if 0 <= int(r["seed"]) < n], extra


def extra_seeds_note(extra: list[int], seeds: int) -> str:
    """What plot and compare say of the rows of seeds `extra` (config_seed_rows) that
    they leave out; at most 8 ids are named."""
    ids = ", ".join(map(str, extra[:8])) + ", ..." * (len(extra) > 8)
    return (f"metrics*.jsonl has rows of seed{'s' * (len(extra) > 1)} {ids}, beyond the "
            f"{seeds} seeds of its config.json: left out")


TRAINING = ("critic_loss", "actor_loss", "q_mean")  # a metrics row's training values


def finite_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def trained_finitely(row: dict) -> bool:
    """Whether a metrics row's training values (TRAINING) are all there and finite.
    The trainer marks a seed diverged where they are not, or where its parameters are
    not (that shows in summary.json's non_finite_seeds), so a non-finite evaluation in
    such a row of a seed the summary does not name came from the simulator."""
    return all(finite_number(row.get(k)) for k in TRAINING)


def classify_evals(rows: list[dict], summary: dict | None,
                   steps=None) -> tuple[dict[int, int], dict[int, list[int]]]:
    """(diverged {seed: env step}, faulted {seed: [env steps]}) of a run's metrics rows
    (a later row for a (seed, step) replaces an earlier one, as in eval_table). A seed
    is diverged from the first step whose eval_return is non-finite in a row that did
    not train finitely (trained_finitely), or from the step summary.json's
    non_finite_seeds gives it, if earlier; a non-finite eval_return in a row that
    trained finitely, before the seed diverged, is faulted (the simulator's: that
    evaluation's every episode, or before jbtd3 averaged the finite ones one episode,
    stepped into non-finite physics), kept to `steps` where given. So is one at env
    step 0, whose row has no training values: the initial policy's parameters are
    finite (the trainer's summary names a seed whose are not)."""
    last = {(int(r["seed"]), int(r["env_step"])): r for r in rows}
    diverged: dict[int, int] = {}
    odd = []
    for (s, t), r in sorted(last.items()):
        if not finite_number(r.get("eval_return", 0.0)):
            if trained_finitely(r) or (t == 0 and not any(k in r for k in TRAINING)):
                odd.append((s, t))
            else:
                diverged[s] = min(t, diverged.get(s, t))
    for s, t in diverged_seeds(summary or {}).items():
        diverged[s] = min(t, diverged.get(s, t))
    keep = None if steps is None else {int(t) for t in steps}
    faulted: dict[int, list[int]] = {}
    for s, t in odd:
        if t < diverged.get(s, t + 1) and (keep is None or t in keep):
            faulted.setdefault(s, []).append(t)
    return dict(sorted(diverged.items())), faulted


def read_evals(folder, seeds: int | None = None) -> Evals:
    """eval_table of the folder's metrics rows."""
    return eval_table(read_metrics(folder), seeds)


def read_curves(folder: Path, seeds: int) -> tuple[list[int], list]:
    """Evaluation steps and per-seed mean returns [seeds] already written."""
    ev = read_evals(folder, seeds)
    ret = ev.metrics.get("eval_return", np.full((seeds, len(ev.steps)), np.nan))
    return [int(t) for t in ev.steps], [ret[:, j] for j in range(len(ev.steps))]


def read_eval_faults(folder: Path, seeds: int) -> dict[str, dict[str, int]]:
    """{seed: {env step: episodes}} of the evaluations written that had episodes
    step into non-finite physics (the rows' eval_faults; rows from before jbtd3
    counted them have none)."""
    ev = read_evals(folder, seeds)
    n = ev.metrics.get("eval_faults", np.zeros((len(ev.seeds), len(ev.steps))))
    out: dict[str, dict[str, int]] = {}
    for i, j in zip(*np.nonzero(np.nan_to_num(n) > 0)):
        out.setdefault(str(int(ev.seeds[i])), {})[str(int(ev.steps[j]))] = int(n[i, j])
    return out


def load_checkpoint_part(folder: Path, like_state, part: tuple[str, ...],
                         name: str = CHECKPOINT):
    """The subtree of the stored state at attribute path `part` (e.g. ("agent",
    "actor")), as host numpy arrays with their stored shapes (the seed axis
    first), whatever devices the run was sharded over; only those leaves are
    read. `like_state`: the trainer's init state, batched or not (abstract is
    fine): only its structure is used. RunFolderError if it cannot be read."""
    import jax
    import orbax.checkpoint as ocp

    paths, _ = jax.tree_util.tree_flatten_with_path(like_state)
    ids = [i for i, (p, _) in enumerate(paths)
           if tuple(_key_name(k) for k in p[:len(part)]) == tuple(part)]
    where = ".".join(map(str, part))
    sub = like_state
    try:
        for key in part:
            sub = sub[key] if isinstance(sub, dict) else getattr(sub, key)
    except (AttributeError, KeyError, TypeError):
        raise RunFolderError(f"the train state has no {where}") from None
    if not ids:  # e.g. a DQN agent's actor: a view of its critic, not stored
        raise RunFolderError(f"no stored arrays at {where} (a part computed from others, "
                             "such as a DQN agent's actor, which is its critic: read that)")
    path = (Path(folder) / name / "state").absolute()
    if not path.is_dir():
        raise RunFolderError(f"{str(Path(folder))!r}: no checkpoint {name}/ (its train "
                             "state) to read")
    try:
        meta = ocp.StandardCheckpointer().metadata(path)
        meta = getattr(meta, "item_metadata", meta)
        item = {str(i): jax.ShapeDtypeStruct(meta[str(i)].shape, meta[str(i)].dtype)
                for i in ids}
        as_numpy = {k: ocp.RestoreArgs(restore_type=np.ndarray) for k in item}  # any devices
        stored = ocp.PyTreeCheckpointer().restore(path, args=ocp.args.PyTreeRestore(
            item=item, restore_args=as_numpy, partial_restore=True))
    except Exception as e:
        raise RunFolderError(f"{path}: checkpoint not readable ({first_line(e)})") from None
    leaves = [np.asarray(stored[str(i)]) for i in ids]
    return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(sub), leaves)


def load_actors(folder: Path, abstract_state, seeds: int):
    """The actor parameters of a run's `seeds` seeds ([seeds, ...] numpy leaves),
    from its checkpoint, or for an algorithm of a group run from the group's
    (checkpoint_home); only the actor's leaves are read. `abstract_state`: the
    trainer's unbatched init state (eval_shape is fine). RunFolderError if the
    checkpoint is unreadable or its actor does not fit."""
    import jax

    home, first = checkpoint_home(folder)
    stored = load_checkpoint_part(home, abstract_state, ("agent", "actor"))
    like = jax.tree_util.tree_leaves(abstract_state.agent.actor)
    out = []
    for arr, x in zip(jax.tree_util.tree_leaves(stored), like):
        if arr.shape[1:] != x.shape or arr.shape[0] < first + seeds:
            raise RunFolderError(
                f"{str(folder)!r}: a checkpoint leaf of the actor has shape {arr.shape}, "
                f"expected [{first + seeds}+ seeds, {', '.join(map(str, x.shape))}]: not "
                "this config's run")
        out.append(arr[first:first + seeds])
    return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(stored), out)


def _key_name(key):
    """The attribute or dict key of one step of a pytree path."""
    for attr in ("name", "key", "idx"):
        if hasattr(key, attr):
            return getattr(key, attr)
    return key


class OneLineParser(argparse.ArgumentParser):
    """argparse whose usage errors are one line ('<name>: error: ...'), exit 2;
    name: the prefix of the program's other errors (default: prog)."""

    def __init__(self, *args, name: str | None = None, **kw):
        super().__init__(*args, **kw)
        self.name = name or self.prog

    def error(self, message):
        print(f"{self.name}: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def cli_exit(main) -> None:
    """Exit with `main()`'s status; output piped into a reader that stops early
    (`| head`) ends quietly with status 0 instead of a BrokenPipeError traceback."""
    try:
        code = main()
        sys.stdout.flush()
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        code = 0
    sys.exit(code)
