"""Check a command line's configs before Hydra launches anything (app side).

``python -m mpcil.run [-m] overrides...`` first composes every job the command would run, the
way Hydra's basic sweeper expands them (``a=1,2 b=x,y`` -> 4 jobs, plus the sweeper params of
the config, e.g. ``experiment=table1``'s rows), and validates each with
:func:`mpcil.config.build.validate`. One bad job stops the launch with one line naming its overrides,
before a parent MLflow run exists. Sweeps that a sweeper samples (optuna's ``interval(a, b)``)
are checked at the ends of each range and at every listed choice. A job whose config hash
already has a FINISHED run in a SQLite store (it will be reused) has only the keys outside the
hash checked (:func:`mpcil.config.build.validate_reused`): skipping it costs no import of training.
"""

from __future__ import annotations

import functools
import itertools
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any, cast

from omegaconf import DictConfig, OmegaConf

from mpcil.config.check import ConfigError, did_you_mean

__all__ = [
    "CONFIG_DIR",
    "check_command_line",
    "check_launcher",
    "check_modes",
    "compose",
    "compose_command_line",
    "compose_job",
    "job_overrides",
    "one_line",
    "prints_config",
]

CONFIG_DIR = Path(__file__).resolve().parents[1] / "conf"
"""The primary config directory (``mpcil/conf``, the repository's ``conf/``)."""

# Hydra flags after which the next argument is the flag's value, not an override
_VALUE_FLAGS = {
    "-cp",
    "--config-path",
    "-cn",
    "--config-name",
    "-cd",
    "--config-dir",
    "--experimental-rerun",
    "-p",
    "--package",
}
# Hydra flags that only print something: nothing runs
_INFO_FLAGS = {
    "-h",
    "--help",
    "--hydra-help",
    "-c",
    "--cfg",
    "-i",
    "--info",
    "--version",
    "-sc",
    "--shell-completion",
    "--resolve",
}
_CFG_FLAGS = {"-c", "--cfg"}
"""Print the composed config: checked like a launch (:func:`check_command_line`)."""
_UNCOMPOSED_FLAGS = {"--hydra-help", "--version", "-sc", "--shell-completion"}
"""Print something that does not depend on the app's config: nothing to check."""
_INFO_TOPICS = {"all", "config", "defaults", "defaults-tree", "plugins", "searchpath", "metrics"}
"""The optional value of ``--info``: Hydra's topics and mpcil's ``metrics``."""
MAX_JOBS = 2000


def _flags(argv: Sequence[str]) -> set[str]:
    return {arg.split("=", 1)[0] for arg in argv if arg.startswith("-")}


def split_argv(argv: Sequence[str]) -> tuple[list[str], bool, bool]:
    """What a Hydra command line asks for.

    Args:
        argv: the arguments after the program name.

    Returns:
        ``(overrides, multirun, info)``: the config overrides, whether ``-m`` is given, and
        whether the command only prints (``--cfg``, ``--help``, ``--info``, ...).
    """
    overrides, multirun, info = [], False, False
    skip = False
    for i, arg in enumerate(argv):
        if skip:
            skip = False
            continue
        flag = arg.split("=", 1)[0]
        following = argv[i + 1] if i + 1 < len(argv) else ""
        if arg in ("-m", "--multirun"):
            multirun = True
        elif flag in _INFO_FLAGS:
            info = True
            if arg in ("-c", "--cfg"):
                skip = True
            elif arg in ("-i", "--info"):
                skip = following in _INFO_TOPICS
        elif flag in _VALUE_FLAGS:
            skip = "=" not in arg
        elif not arg.startswith("-"):
            overrides.append(arg)
    return overrides, multirun, info


_MODES = {
    "-m": "-m",
    "--multirun": "-m",
    "-c": "--cfg",
    "--cfg": "--cfg",
    "-i": "--info",
    "--info": "--info",
    "-sc": "--shell-completion",
    "--shell-completion": "--shell-completion",
}
"""Hydra's modes, of which a command line takes one."""


def check_modes(argv: Sequence[str]) -> None:
    """Hydra runs one of ``-m``, ``--cfg``, ``--info``, ``--shell-completion`` (it raises a
    ValueError with a traceback for two): one line instead.

    Args:
        argv: the command line after the program.

    Raises:
        ConfigError: two of them on the command line.
    """
    modes = list(dict.fromkeys(_MODES[f] for f in _flags(argv) if f in _MODES))
    if len(modes) > 1:
        raise ConfigError(
            f"{' and '.join(sorted(modes))} do not combine; accepted: one of -m, --cfg, --info, "
            "--shell-completion (--cfg job shows one job: give it that job's overrides)"
        )


def prints_config(argv: Sequence[str]) -> bool:
    """Whether the command line asks Hydra to print the composed config (``--cfg``, ``-c``).

    Args:
        argv: the command line after the program.

    Returns:
        True if it has ``--cfg`` or ``-c``.
    """
    return bool(_flags(argv) & _CFG_FLAGS)


def compose(overrides: Sequence[str], hydra_config: bool = True) -> DictConfig:
    """Compose the app's config with ``overrides`` through Hydra's compose API (inside a running
    app, its search path; else the package's config directory).

    Args:
        overrides: Hydra overrides, e.g. ``["policy=nnmpc", "seed=3"]``.
        hydra_config: include the ``hydra`` node (its runtime choices).

    Returns:
        The composed config.
    """
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    if GlobalHydra.instance().is_initialized():
        return hydra_compose("config", overrides=list(overrides), return_hydra_config=hydra_config)
    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3", job_name="mpcil"):
        return hydra_compose("config", overrides=list(overrides), return_hydra_config=hydra_config)


def one_line(exc: BaseException) -> str:
    """A Hydra / OmegaConf composition error as one line naming the key and what is accepted.

    Args:
        exc: the error Hydra raised.

    Returns:
        The line, e.g. ``policy=nmpc: no such option (did you mean nnmpc?); accepted: ...``.
    """
    text = str(exc).strip()
    if exc.__cause__ is not None and str(exc.__cause__).strip() not in text:
        text += "\n" + str(exc.__cause__).strip()
    missing = re.search(r"Could not find '([^']+)'", text)
    options = re.search(r"Available options in '([^']+)':\n((?:\t.*\n?)+)", text)
    if missing and options:
        group, choice = (
            missing.group(1).rsplit("/", 1) if "/" in missing.group(1) else ("", missing.group(1))
        )
        listed = [o.strip() for o in options.group(2).splitlines() if o.strip()]
        close = did_you_mean(choice, listed)
        return f"{group}={choice}: no such option{close}; accepted: {', '.join(listed)}"
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    lines = [
        ln
        for ln in lines
        if not ln.startswith(("object_type", "Config search path", "Set the environment"))
    ]
    return "; ".join(lines)


def _accepted_keys(overrides: Sequence[str], failing: str) -> str:
    """For ``Could not override 'a.b.c'``: the close matches among the keys ``a.b`` does have,
    and all of them (Hydra's own hint would be to append the typo with ``+``)."""
    parts = failing.lstrip("+~").split("=", 1)[0].split(".")
    try:
        cfg = compose([o for o in overrides if o != failing], hydra_config=False)
    except Exception:  # noqa: BLE001 - best effort: the error itself is reported anyway
        return ""
    for depth in range(len(parts) - 1, -1, -1):  # the deepest node of the key that exists
        parent = ".".join(parts[:depth])
        node = OmegaConf.select(cfg, parent) if parent else cfg
        if hasattr(node, "keys"):
            break
    keys = [str(k) for k in node.keys()]
    if not keys:
        return ""
    close = did_you_mean(parts[depth], keys, prefix=f"{parent}." if parent else "")
    return f"{close}; accepted keys of {parent or 'the config'}: {', '.join(keys)}"


def compose_or_explain(overrides: Sequence[str]) -> DictConfig:
    """Compose, turning a composition error into a one-line :class:`ConfigError`.

    Args:
        overrides: Hydra overrides.

    Returns:
        The composed config.

    Raises:
        ConfigError: an unknown option or key (with the close matches and the accepted ones), or
            a key given with ``+`` that exists.
    """
    try:
        return compose(overrides)
    except Exception as exc:  # noqa: BLE001 - Hydra raises several types; all are config errors
        text = one_line(exc)
        failing = re.search(r"Could not override '([^']+)'", str(exc))
        exists = re.search(r"An item is already at '([^']+)'", str(exc))
        if exists:
            key = exists.group(1)
            text = f"{key} is already a config key: set it without '+' ({key}=...)"
        elif failing:
            key = failing.group(1)
            text = f"{key}: no such config key"
            match = next((o for o in overrides if o.lstrip("+~").split("=", 1)[0] == key), None)
            if match:
                text += _accepted_keys(overrides, match)
        raise ConfigError(text) from None


JOB_CACHE = 64
"""Compositions :func:`compose_job` keeps (the most recent)."""


def compose_job(overrides: Sequence[str]) -> DictConfig:
    """The config of one job, :func:`compose_or_explain` of ``overrides``, read-only: the one
    composition the preflight (every job of a sweep) and the findings
    (:func:`mpcil.findings.factor_changes`, a row with and without a factor) both use.

    Composed once per process for the same overrides, Hydra context (in a running app or not:
    the config search path may differ) and working directory, the last :data:`JOB_CACHE` kept: the findings ask for a
    row's config once per condition, and each composition costs tens of milliseconds.

    Args:
        overrides: the job's overrides.

    Returns:
        The composed config (read-only, shared by every caller).

    Raises:
        ConfigError: the composition fails (one line; nothing is kept).
    """
    from hydra.core.global_hydra import GlobalHydra

    # the Hydra context and the working directory (Hydra records it: hydra.runtime.cwd)
    context = (GlobalHydra.instance().is_initialized(), os.getcwd())
    split = _split_values(overrides)
    if split is not None:
        try:
            return _compose_with_values(split[0], split[1], tuple(overrides), context)
        except Exception:  # noqa: BLE001 - composed in full below, which explains any error
            pass
    return _compose_job(tuple(overrides), context)


@functools.lru_cache(maxsize=JOB_CACHE)
def _compose_job(overrides: tuple[str, ...], context: tuple[bool, str]) -> DictConfig:
    del context  # part of the cache key only
    cfg = compose_or_explain(overrides)
    OmegaConf.set_readonly(cfg, True)  # shared by every caller: nobody may change it
    return cfg


@functools.lru_cache(maxsize=1)
def _top_level_scalars() -> frozenset[str]:
    """The keys that ``conf/config.yaml`` itself sets to a scalar (``seed``, ``progress``, ...):
    an override of one of them sets a value, it never selects a config group."""
    import yaml

    primary = yaml.safe_load((CONFIG_DIR / "config.yaml").read_text()) or {}
    return frozenset(
        str(k) for k, v in primary.items() if k != "defaults" and not isinstance(v, dict | list)
    )


def _split_values(overrides: Sequence[str]) -> tuple[tuple[str, ...], tuple[str, ...]] | None:
    """``overrides`` as (the ones that shape the composition, plain value changes), or None
    when there is no value change to split off.

    A value change is ``key=value`` without a prefix (``+``, ``++``, ``~``) or a package (``@``)
    whose key is dotted (``demos.seed``, ``hydra.launcher.partition``) or a scalar of the
    primary config (``seed``). Hydra applies such overrides after it has composed the defaults
    list (config groups), in their command-line order, so composing the rest once and applying
    them after gives the same config: the jobs of a sweep that differ only in seeds share one
    composition.
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.core.override_parser.types import OverrideType

    try:
        parsed = OverridesParser.create().parse_overrides(list(overrides))
    except Exception:  # noqa: BLE001 - composed in full, which reports the syntax error
        return None
    scalars = _top_level_scalars()
    base, values = [], []
    for text, o in zip(overrides, parsed):
        key = o.key_or_group
        plain = o.type == OverrideType.CHANGE and o.package is None and not o.is_sweep_override()
        if plain and "/" not in key and ("." in key or key in scalars):
            values.append(text)
        else:
            base.append(text)
    return (tuple(base), tuple(values)) if values else None


@functools.lru_cache(maxsize=JOB_CACHE)
def _compose_with_values(
    base: tuple[str, ...],
    values: tuple[str, ...],
    overrides: tuple[str, ...],
    context: tuple[bool, str],
) -> DictConfig:
    """:func:`_compose_job` of ``base``, then the value changes applied as Hydra applies
    them (``OmegaConf.update`` with ``merge=True``); an unknown key raises, and the caller
    composes in full, which names it."""
    import copy

    from hydra._internal.config_loader_impl import get_overrides_dirname
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from omegaconf import open_dict

    cfg = copy.deepcopy(_compose_job(base, context))
    OmegaConf.set_readonly(cfg, False)
    parser = OverridesParser.create()
    for o in parser.parse_overrides(list(values)):
        if OmegaConf.select(cfg, o.key_or_group, default=_ABSENT) is _ABSENT:
            raise KeyError(o.key_or_group)  # Hydra: "Could not override"
        OmegaConf.update(cfg, o.key_or_group, o.value(), merge=True)
    if "hydra" in cfg:  # what Hydra records of the command line, in its order
        parsed = parser.parse_overrides(list(overrides))
        app = [o for o in parsed if not o.is_hydra_override()]
        dirname = cfg.hydra.job.config.override_dirname
        with open_dict(cfg):
            cfg.hydra.overrides.task = [o.input_line for o in app]
            cfg.hydra.overrides.hydra = [o.input_line for o in parsed if o.is_hydra_override()]
            cfg.hydra.job.override_dirname = get_overrides_dirname(
                overrides=app,
                exclude_keys=list(dirname.exclude_keys),
                item_sep=dirname.item_sep,
                kv_sep=dirname.kv_sep,
            )
    OmegaConf.set_readonly(cfg, True)
    return cfg


_ABSENT = object()


def _expand(override: Any) -> list[str] | None:
    """The values a sweep override stands for, as ``key=value`` strings (None: not a sweep)."""
    from hydra.core.override_parser.types import ValueType

    if not override.is_sweep_override():
        return None
    key = override.get_key_element()
    if override.value_type in (
        ValueType.CHOICE_SWEEP,
        ValueType.SIMPLE_CHOICE_SWEEP,
        ValueType.RANGE_SWEEP,
        ValueType.GLOB_CHOICE_SWEEP,
    ):
        return [f"{key}={v}" for v in override.sweep_string_iterator()]
    if override.value_type is ValueType.INTERVAL_SWEEP:
        iv = override.value()
        return [f"{key}={iv.start}", f"{key}={iv.end}"]
    return None


def job_overrides(overrides: Sequence[str], multirun: bool) -> list[list[str]]:
    """The override list of every job the command line runs (one for a plain run).

    Args:
        overrides: the command line's overrides.
        multirun: whether it is a sweep (``-m``).

    Returns:
        One list of overrides per job, the sweep expanded (command-line and
        ``hydra.sweeper.params`` sweeps, as Hydra's basic sweeper does).

    Raises:
        ConfigError: more than :data:`MAX_JOBS` jobs.
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser

    if not multirun:
        return [list(overrides)]
    parser = OverridesParser.create()
    parsed = parser.parse_overrides(list(overrides))
    # input_line is set on every override parsed from a string
    base = [o.input_line for o in parsed if not o.is_sweep_override() and o.input_line is not None]
    cfg = compose_job(base)
    params = OmegaConf.select(cfg, "hydra.sweeper.params")
    config_sweeps = (
        [f"{k}={v}" for k, v in cast(dict[str, Any], OmegaConf.to_container(params) or {}).items()]
        if params is not None
        else []
    )
    swept: dict[str, list[str]] = {}
    for o in [*parser.parse_overrides(config_sweeps), *parsed]:
        values = _expand(o)
        if values is not None:
            swept[o.get_key_element()] = values  # the command line wins over the config
        else:  # a plain value on the command line replaces the config's sweep of that key
            swept.pop(o.get_key_element(), None)
    keys = list(swept)
    jobs = [base + list(combo) for combo in itertools.product(*(swept[k] for k in keys))]
    if len(jobs) > MAX_JOBS:
        raise ConfigError(
            f"the sweep has {len(jobs)} jobs; accepted: at most {MAX_JOBS} "
            "(split it, or use a sweeper that samples)"
        )
    return jobs


def compose_command_line(argv: Sequence[str]) -> int:
    """Compose every job of ``argv`` (no validation); return the number of jobs.

    What a command that only prints (``--help``, ``--info``, ``--cfg``) needs: its overrides
    compose, else the one line of :func:`compose_or_explain` instead of Hydra's own message.

    Args:
        argv: the command line after the program.

    Returns:
        The number of jobs composed.

    Raises:
        ConfigError: one line naming the job (in a sweep) and the override that fails.
    """
    check_modes(argv)
    overrides, multirun, _ = split_argv(argv)
    jobs = job_overrides(overrides, multirun)
    for i, job in enumerate(jobs):
        try:
            compose_job(job)
        except ConfigError as exc:
            if multirun:
                raise _in_job(exc, i, jobs) from None
            raise
    return len(jobs)


def _in_job(exc: ConfigError, i: int, jobs: Sequence[Sequence[str]]) -> ConfigError:
    """``exc`` of a sweep's job ``i``, its line prefixed with the job and its overrides."""
    job = jobs[i]
    return ConfigError(f"job {i} of {len(jobs)} ({' '.join(job) or 'defaults'}): {exc}")


def _reused(cfg: DictConfig, base_dir: str | os.PathLike | None) -> bool:
    """Whether the job's config hash has a FINISHED run in its SQLite store, which the job will
    reuse (:mod:`mpcil.tracking.resume`): then only the keys outside the hash are checked, and nothing
    that training needs is imported. Any other store, or any doubt: False (checked in full)."""
    if not OmegaConf.select(cfg, "tracking.resume", default=True):
        return False
    try:
        from mpcil.config.build import resume_key
        from mpcil.tracking.resume import sqlite_finished

        uri = str(cfg.tracking.uri).strip()
        if not uri.startswith("sqlite:///"):
            return False
        db = Path(uri[len("sqlite:///") :])  # as resolve_uri makes it, without its mkdir
        db = db if db.is_absolute() else Path(base_dir or os.getcwd()) / db
        if not db.is_file():
            return False
        key = resume_key(cfg, base_dir)
        return (
            sqlite_finished(f"sqlite:///{db.resolve()}", str(cfg.tracking.experiment), key)
            is not None
        )
    except Exception:  # noqa: BLE001 - validated in full, which says what is wrong
        return False


def check_command_line(argv: Sequence[str], base_dir: str | os.PathLike | None = None) -> int:
    """Validate every job of ``argv`` before anything is launched.

    A command that prints the composed config (``--cfg job``) is checked as its launch would be;
    one that prints something else about the config (``--help``, ``--info``) is only composed (0
    jobs validated); ``--version``, ``--hydra-help`` and shell completion are not checked.

    Args:
        argv: the arguments after the program name.
        base_dir: the launch directory (relative paths, the SQLite store).

    Returns:
        The number of jobs validated.

    Raises:
        ConfigError: one line naming the job (its overrides) and the problem.
    """
    from mpcil.config.build import validate, validate_reused

    check_modes(argv)
    overrides, multirun, info = split_argv(argv)
    if info and not prints_config(argv):
        if not _flags(argv) & _UNCOMPOSED_FLAGS:
            compose_command_line(argv)
        return 0
    jobs = job_overrides(overrides, multirun)
    places: dict[tuple[str, str], int] = {}  # (what, value) -> the first job naming it
    for i, job in enumerate(jobs):
        try:
            cfg = compose_job(job)
            for place in _places(cfg, multirun):
                places.setdefault(place, i)
            if (
                not multirun
                and OmegaConf.select(cfg, "hydra.runtime.choices.experiment") == "table1"
            ):
                raise ConfigError(
                    "experiment=table1 is a sweep over the Table 1 rows: run it "
                    "with -m, e.g. python -m mpcil.run -m experiment=table1"
                )
            if cfg.get("info"):
                continue
            if _reused(cfg, base_dir):
                validate_reused(cfg)
            else:
                validate(cfg, base_dir)
        except ConfigError as exc:
            if multirun:
                raise _in_job(exc, i, jobs) from None
            raise
    for (what, value), i in places.items():
        try:
            check_place(what, value, base_dir)
        except ConfigError as exc:
            if multirun and len(jobs) > 1 and len({v for w, v in places if w == what}) > 1:
                raise _in_job(exc, i, jobs) from None
            raise
    return len(jobs)


def _places(cfg: DictConfig, multirun: bool) -> list[tuple[str, str]]:
    """Where a job writes: its store (``tracking.uri``) and Hydra's output directory."""
    out = []
    uri = OmegaConf.select(cfg, "tracking.uri", default=None)
    if uri is not None:
        out.append(("tracking.uri", str(uri)))
    key = "hydra.sweep.dir" if multirun else "hydra.run.dir"
    try:
        folder = OmegaConf.select(cfg, key, default=None)
    except Exception:  # noqa: BLE001 - an interpolation Hydra resolves only at launch
        folder = None
    if folder is not None:
        out.append((key, str(folder)))
    return out


def check_place(what: str, value: str, base_dir: str | os.PathLike | None = None) -> None:
    """Refuse a store or an output directory nothing can be written to, before any run.

    ``tracking.uri``: :func:`mpcil.tracking.store_problem` (a directory, a damaged, truncated
    or read-only SQLite file, a full disk). ``hydra.run.dir`` / ``hydra.sweep.dir``: its
    nearest existing directory must take a new directory (probed by making and removing an
    empty one) on a file system with free space. Nothing is left behind.

    Args:
        what: ``tracking.uri``, ``hydra.run.dir`` or ``hydra.sweep.dir``.
        value: its composed value.
        base_dir: the launch directory relative paths are in (default: the current one).

    Raises:
        ConfigError: one line naming the key, the value, what is wrong and what is accepted.
    """
    from mpcil.tracking import TrackingError, resolve_uri, store_problem

    base = Path(base_dir) if base_dir is not None else Path.cwd()
    if what == "tracking.uri":
        try:
            problem = store_problem(resolve_uri(value, base, make_dirs=False))
        except TrackingError as exc:
            raise ConfigError(str(exc)) from None
        if problem is not None:
            raise ConfigError(problem)
        return
    path = Path(value).expanduser()
    path = path if path.is_absolute() else base / path
    existing = path
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    accepted = (
        f"accepted: a directory this user can write, on a file system with free space, "
        f"e.g. {what}=outputs/my-run"
    )
    if not existing.is_dir():
        raise ConfigError(f"{what}={value}: {existing} is not a directory; {accepted}")
    import tempfile

    try:
        os.rmdir(tempfile.mkdtemp(prefix=".mpcil-probe-", dir=existing))
    except OSError as exc:
        raise ConfigError(
            f"{what}={value}: nothing can be written in {existing} ({exc.strerror or exc}); "
            f"{accepted}"
        ) from None
    st = os.statvfs(existing)
    if st.f_bavail == 0 and st.f_blocks > 0:
        raise ConfigError(f"{what}={value}: {existing} is on a full file system; {accepted}")


def check_launcher(argv: Sequence[str], base_dir: str | os.PathLike | None = None) -> None:
    """Check, before a sweep is submitted, that its launcher's scheduler and the tracking
    store answer (:func:`mpcil.config.launchcheck.check_launch`); a plain run or a command that only
    prints is not checked.

    Args:
        argv: the command line after the program.
        base_dir: the launch directory (a relative SQLite path is resolved against it).

    Raises:
        ConfigError: one line naming the key and what is accepted.
    """
    from mpcil.config.launchcheck import check_launch
    from mpcil.tracking import TrackingError, resolve_uri

    overrides, multirun, info = split_argv(argv)
    if not multirun or info:
        return
    cfg = compose_job(job_overrides(overrides, multirun)[0])
    if cfg.get("info"):
        return
    try:
        launcher = OmegaConf.to_container(cfg.hydra.launcher, resolve=True)
    except Exception:  # noqa: BLE001 - an interpolation of the run's own: checked as written
        launcher = OmegaConf.to_container(cfg.hydra.launcher, resolve=False)
    try:
        uri = resolve_uri(cfg.tracking.uri, base_dir)
    except TrackingError as exc:
        raise ConfigError(str(exc)) from None
    check_launch({"hydra": {"launcher": launcher}}, uri)
