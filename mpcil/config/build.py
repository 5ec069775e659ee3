"""From a composed config to the objects of one row: validate, then instantiate (app side).

    cfg = compose("config", overrides=["experiment=row4_nnmpc_sl_rate"], return_hydra_config=True)
    validate(cfg)                 # ConfigError naming the key and what is accepted, or nothing
    row = build_row(cfg)          # a mpcil.experiment.pipeline.Row of plain objects
    run_row(row, tracker)

Validation is the constructors' signatures (:mod:`mpcil.config.check`) plus the few checks that
span groups (a policy's supported actions, a stage that needs NN setpoints, the MPC horizon a
look-ahead gives, demonstrations long enough for one window). It runs before any MLflow run
exists, for every job of a sweep (:mod:`mpcil.config.preflight`). This module and :mod:`mpcil.run` are
the only places that know Hydra; the library gets plain objects.

Python callers build single objects from the same config nodes through
:mod:`mpcil.config.factories` (``make_policy``, ``policy_factory``, ``plant_factory``).
"""

from __future__ import annotations

import functools
import inspect
import math
import os
import re
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from mpcil.config.check import (
    ConfigError,
    Problem,
    Rule,
    check_policy_size,
    check_targets,
    check_values,
    integer_at_least,
    locate,
    number_in,
    one_of,
    raise_first,
)
from mpcil.experiment.pipeline import DemoSource, Row

if TYPE_CHECKING:
    from mpcil.core.track import Track
    from mpcil.demos.sources import FileDemos

__all__ = [
    "ConfigError",
    "build_row",
    "choices_of",
    "row_label",
    "row_params",
    "resume_key",
    "validate",
    "validate_reused",
    "value_rules",
    "INJECTED",
    "PARAM_EXCLUDE",
    "PARAM_ALIASES",
    "typed_key",
]

INJECTED = {
    "policy": ("track", "demos", "max_params"),
    "plant": ("track",),
    "algo": ("plant",),
    "demos": ("max_mb",),
}
"""Constructor arguments the app passes itself, per config group (not config keys)."""

PARAM_EXCLUDE = (
    "hydra",
    "tracking",
    "info",
    "progress",
    "threads",
    "objective",
    "limits",
    "findings",
)
"""Top-level keys not logged as MLflow params (they do not change a run's result)."""

PARAM_ALIASES = {
    "action.name": "action",
    "lookahead.d_la": "d_la",
    "policy.backend": "backend",
    "demos.path": "demos_path",
    "demos.n_laps": "demos_laps",
    "demos.seed": "demos_seed",
    "track.seed": "track_seed",
    "eval_track.seed": "eval_track_seed",
}
"""Config keys whose value is already a table-axis param (the axis is logged, not the key)."""

SEED_LIMIT = 2**32

CEILING_DEFAULTS = {"laps": 10, "drivers": 4}
"""The paper budget's noise ceiling (``budget.ceiling_laps``, ``budget.ceiling_drivers``)."""

LIMITS = {"demos_file_mb": (float, "MB"), "policy_params": (int, "trainable parameters")}
"""The keys of the top-level ``limits`` node: size limits checked before a file is read or a
network allocated. They refuse inputs and change no result (not in the resume hash)."""


MAGNITUDE = 1e12
"""Largest physical quantity accepted (kg, kg m^2, m, N/rad, ...): beyond it a value is a typo
or an overflow in the making, never a car."""

_PHYSICAL = number_in(0.0, MAGNITUDE)
_POSITIVE = number_in(0.0)
_LR = "a finite learning rate > 0 (a negative one ascends the loss)"
_PLANT_PHYSICAL = (
    "mass",
    "yaw_inertia",
    "lf",
    "lr",
    "track_front",
    "track_rear",
    "gravity",
    "nominal_load",
    "mu",
    "stiffness_front",
    "stiffness_rear",
    "steering_ratio",
    "max_wheel_angle",
    "substep",
)
"""Keys of a plant node that are physical quantities > 0 (when the plant has them)."""


_FAILURE_SHARE = Rule(
    "tracking.max_mpc_failure_share",
    number_in(0.0, 1.0, low_open=False, nullable=True),
    "a share in [0, 1] (0.05: 5 %), or null (no limit)",
)


def value_rules(lap_seconds: float) -> tuple[Rule, ...]:
    """The accepted ranges of the config's values, checked by :func:`validate`.

    The first rule whose pattern matches a dotted key decides; keys no rule matches are
    checked by their constructors only.

    Args:
        lap_seconds: the duration of one lap of the paper's road at the demonstrations' speed,
            the longest training window.

    Returns:
        The rules: key pattern -> check and what is accepted.
    """
    from mpcil import metrics

    physical = f"a finite number in (0, {MAGNITUDE:g}]"
    window = f"a finite duration in (0, {lap_seconds:.4g}] s (one lap)"
    return (
        Rule("model.*", _PHYSICAL, physical),
        *(Rule(f"plant.{key}", _PHYSICAL, physical) for key in _PLANT_PHYSICAL),
        Rule(
            "plant.steer_rate_limit",
            number_in(0.0, nullable=True),
            "a finite rate > 0 (rad/s) or null (no limit)",
        ),
        *policy_rules(),
        Rule("budget.ceiling_*", integer_at_least(0), "an integer >= 0 (0: no such ceiling)"),
        Rule(
            "budget.stop_patience",
            lambda v: v is None or integer_at_least(1)(v),
            "a number of epochs >= 1, or null (no stopping rule)",
        ),
        Rule(
            "budget.stop_min_change",
            number_in(0.0, 1.0, low_open=False, high_open=True),
            "a fraction in [0, 1) of the best validation loss (0.01: 1 %)",
        ),
        Rule(
            "budget.val_share",
            number_in(0.0, 1.0, high_open=True, nullable=True),
            "a share in (0, 1) of the windows (0.2: 20 %), or null (val_windows, cl_val_windows)",
        ),
        Rule("algo.stages.*.lr", _POSITIVE, _LR),
        Rule("algo.stages.*.*_lr", _POSITIVE, _LR),
        Rule("data.overlap", number_in(0.0, 1.0, low_open=False, high_open=True), "[0, 1)"),
        Rule("data.ol_seconds", number_in(0.0, lap_seconds), window),
        Rule("data.cl_seconds", number_in(0.0, lap_seconds), window),
        Rule(
            "objective.metric",
            one_of(metrics.names()),
            f"a registered metric (--info metrics): {', '.join(metrics.names())}",
            "is not a metric",
        ),
        Rule(
            "tracking.max_mpc_failure_share",
            number_in(0.0, 1.0, low_open=False, nullable=True),
            "a share in [0, 1] (0.05: 5 %), or null (no limit)",
        ),
    )


def policy_rules() -> tuple[Rule, ...]:
    """The accepted ranges of the ``policy`` node's values (part of :func:`value_rules`).

    Returns:
        The rules of the keys ``policy.*``.
    """
    from mpcil.mpc.qp_backend import QPBackend

    return (
        Rule(
            "policy.mpc.limits.*",
            _POSITIVE,
            "a finite bound > 0 (each box |x| <= bound must leave room for a solution)",
        ),
        Rule("policy.mpc.lane_penalty_*", number_in(0.0, low_open=False), "a finite number >= 0"),
        Rule(
            "policy.mpc.qp.engine",
            one_of(QPBackend.ENGINES),
            ", ".join(QPBackend.ENGINES),
            "is unknown",
        ),
        Rule("policy.mpc.qp.max_iter", integer_at_least(1), "an integer >= 1"),
        Rule("policy.mpc.qp.tol*", _POSITIVE, "a finite tolerance > 0"),
        Rule("policy.mpc.qp.table_step", _POSITIVE, "a finite step > 0 (m)"),
        Rule("policy.mpc.casadi.*max_iter", integer_at_least(1), "an integer >= 1"),
        Rule("policy.mpc.casadi.tol", _POSITIVE, "a finite tolerance > 0"),
        Rule(
            "policy.mpc.casadi.qp_tol",
            number_in(0.0, nullable=True),
            "a finite tolerance > 0, or null (tol / 100)",
        ),
        Rule("policy.lr", _POSITIVE, _LR),
        Rule("policy.*_lr", _POSITIVE, _LR),
    )


def lap_seconds() -> float:
    """One lap of the paper's road at the demonstrations' speed.

    Returns:
        The lap's duration in s, rounded to 1 ns (86.4).
    """
    from mpcil.core.track import Track
    from mpcil.core.vehicle import V_X

    return round(float(Track.paper().length / V_X), 9)


# --------------------------------------------------------------------------- reading the config
def _container(cfg: DictConfig | Mapping[str, Any], resolve: bool = True) -> dict[str, Any]:
    """``cfg`` as plain dicts and lists, without the ``hydra`` node (whose interpolations only
    resolve inside a running app)."""
    if isinstance(cfg, DictConfig):
        if "hydra" in cfg and cfg._get_parent() is None:
            cfg = OmegaConf.masked_copy(cfg, [str(k) for k in cfg.keys() if k != "hydra"])
        out = cast(dict[str, Any], OmegaConf.to_container(cfg, resolve=resolve))  # a DictConfig
    else:
        out = dict(cfg)
    out.pop("hydra", None)
    return out


def choices_of(cfg: DictConfig | Mapping[str, Any]) -> dict[str, str]:
    """The group choices of a composed config (``policy: nnmpc``, ...).

    From ``cfg.hydra.runtime.choices`` (compose with ``return_hydra_config=True``), else from the
    running Hydra app, else derived from the targets (``kind`` / ``name`` of the classes).

    Args:
        cfg: a composed config, or its plain mapping.

    Returns:
        ``{group: option}``; the held-out road's choice under ``eval_track``.
    """
    node = OmegaConf.select(cfg, "hydra.runtime.choices") if isinstance(cfg, DictConfig) else None
    if node is None:
        try:
            from hydra.core.hydra_config import HydraConfig

            node = HydraConfig.get().runtime.choices
        except (ValueError, ImportError):
            node = None
    chosen = {str(k): str(v) for k, v in (node or {}).items() if v is not None}
    if f"track@{EVAL_TRACK}" in chosen:  # the held-out road: the track group at eval_track
        chosen[EVAL_TRACK] = chosen.pop(f"track@{EVAL_TRACK}")
    c = _container(cfg)

    def attr(group: str, name: str, default: str) -> str:
        try:
            return str(getattr(locate(c[group]["_target_"]), name))
        except Exception:  # noqa: BLE001 - a best guess for a label only
            return default

    derived = {
        "policy": attr("policy", "kind", "policy"),
        "plant": attr("plant", "name", "plant"),
        "demos": attr("demos", "source", "demos"),
        "algo": "_".join((c.get("algo") or {}).get("stages") or {}) or "none",
        "action": str((c.get("action") or {}).get("name", "")),
        "budget": "custom",
        "track": road_name(c.get("track", _PAPER_ROAD)),
        EVAL_TRACK: road_name(c.get(EVAL_TRACK)),
    }
    out = {**derived, **{k: v for k, v in chosen.items() if k in derived}}
    if c.get(EVAL_TRACK) is None:  # eval_track=null: no held-out evaluation
        out[EVAL_TRACK] = "none"
    return out


_PAPER_ROAD = {"_target_": "mpcil.core.track.Track.paper"}
"""The road of a config without a ``track`` node (a library caller's): the paper's."""

EVAL_TRACK = "eval_track"
"""The config key of the held-out road (a node of the ``track`` group, or null: none)."""


def road_name(node: Any) -> str:
    """The option of the ``track`` group a road node is (``paper``, ``mirrored``,
    ``generated``: the name of its ``_target_``), or ``none`` for no node.

    Args:
        node: a road's config node (a mapping with ``_target_``), or None.

    Returns:
        The road's option name.
    """
    if not isinstance(node, Mapping):
        return "none"
    return str(node.get("_target_", "custom")).rsplit(".", 1)[-1]


def row_label(cfg: DictConfig, choices: Mapping[str, str] | None = None) -> str:
    """A row's label: ``cfg.row``, or one derived from the choices.

    Args:
        cfg: a composed config.
        choices: its group choices (default: :func:`choices_of`).

    Returns:
        The label, e.g. ``nnmpc_sl_delta_rate_d30`` (``human`` for the replay policy).
    """
    if cfg.get("row"):
        return str(cfg.row)
    ch = dict(choices or choices_of(cfg))
    if _policy_class(cfg) is not None and getattr(
        _policy_class(cfg), "replays_demonstrations", False
    ):
        return "human"
    d_la = cfg.lookahead.d_la
    d_la = f"{d_la:g}" if isinstance(d_la, (int, float)) else str(d_la)
    return f"{ch['policy']}_{ch['algo']}_{ch['action']}_d{d_la}"


def _is_interpolation(value: object) -> bool:
    return isinstance(value, str) and value.startswith("${") and value.endswith("}")


def _leaves(raw: Any, res: Any, prefix: str) -> Iterator[tuple[str, Any]]:
    if isinstance(raw, Mapping):
        for k, v in raw.items():
            if _is_interpolation(v):
                continue  # logged once, where it is defined
            yield from _leaves(v, res[k], f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(raw, list) and any(isinstance(v, (Mapping, list)) for v in raw):
        for i, v in enumerate(raw):
            yield from _leaves(v, res[i], f"{prefix}.{i}")
    else:
        yield prefix, res


def row_params(cfg: DictConfig, choices: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The run's MLflow params: the table axes plus every config value under its dotted key.

    The axes: ``row, policy, algo, action, d_la, plant, backend, seed, budget, demos,
    demos_path, demos_laps, demos_seed, track, track_seed, eval_track, eval_track_seed`` (the
    roads' option names and seeds; ``none``: no held-out road). Then each leaf, e.g. ``budget.ol_epochs``,
    ``policy.lr``, ``plant.steer_lag`` (an interpolation is logged where it is defined), each
    value once: a key whose value is an axis (:data:`PARAM_ALIASES`, e.g. ``action.name``) and
    the ``_target_`` class paths (the axes name the choices; ``config.yaml`` has the classes)
    are left out.

    Args:
        cfg: the composed config.
        choices: the group choices (default: :func:`choices_of`).

    Returns:
        The params, axes first.
    """
    ch = dict(choices or choices_of(cfg))
    c = _container(cfg)
    demos = c.get("demos") or {}
    source = ch.get("demos", "demos")
    is_file = "path" in demos
    params: dict[str, Any] = {
        "row": row_label(cfg, ch),
        "policy": ch["policy"],
        "algo": ch["algo"],
        "action": ch["action"],
        "d_la": float(c["lookahead"]["d_la"]),
        "plant": ch["plant"],
        "backend": str(c["policy"].get("backend") or "none"),
        "seed": c.get("seed"),
        "budget": ch["budget"],
        "demos": source,
        "demos_path": str(demos.get("path")) if is_file else "none",
        "demos_laps": demos.get("n_laps", "file"),
        "demos_seed": demos.get("seed", "file"),
        "track": road_name(c.get("track", _PAPER_ROAD)),  # from the node: Hydra names
        "track_seed": (c.get("track") or {}).get("seed", "none"),  # it track@eval_track
        EVAL_TRACK: road_name(c.get(EVAL_TRACK)),
        "eval_track_seed": (c.get(EVAL_TRACK) or {}).get("seed", "none"),
    }
    raw = {k: v for k, v in _container(cfg, resolve=False).items() if k not in PARAM_EXCLUDE}
    res = {k: v for k, v in c.items() if k not in PARAM_EXCLUDE}
    for key, value in _leaves(raw, res, ""):
        if key in params or key in PARAM_ALIASES or key.rsplit(".", 1)[-1] == "_target_":
            continue
        params[key] = value
    return params


# --------------------------------------------------------------------------- validation
def _policy_class(cfg: DictConfig) -> Any:
    try:
        return locate(str(cfg.policy._target_))
    except Exception:  # noqa: BLE001 - reported by check_targets
        return None


_INTERPOLATION = re.compile(r"^\$\{([A-Za-z_][\w.]*)\}$")


def typed_key(raw: Mapping[str, Any], path: str) -> str:
    """The key a user sets to change the value at ``path``: ``path`` itself, or the key it
    interpolates (``policy.seed: ${seed}`` -> ``seed``, followed through chains).

    Args:
        raw: the unresolved config as plain dicts and lists.
        path: a dotted key of it (list items by index).

    Returns:
        The dotted key to name in a message.
    """
    seen = {path}
    while True:
        node: Any = raw
        for part in path.split("."):
            if isinstance(node, Mapping) and part in node:
                node = node[part]
            elif isinstance(node, list) and part.isdigit() and int(part) < len(node):
                node = node[int(part)]
            else:
                return path
        match = _INTERPOLATION.match(node) if isinstance(node, str) else None
        if match is None or match.group(1) in seen:
            return path
        path = match.group(1)
        seen.add(path)


def _as_typed(problem: Problem, raw: Mapping[str, Any]) -> Problem:
    """``problem`` named by the key the user typed (:func:`typed_key`), the node it reached kept
    in the message: ``seed: 'abc' is not an integer (...; used as policy.seed)``."""
    key = typed_key(raw, problem.path) if problem.path else problem.path
    if key == problem.path:
        return problem
    message = problem.message
    message = message[:-1] + f"; used as {problem.path})" if message.endswith(")") else message
    if problem.path not in message:
        message += f" (used as {problem.path})"
    return Problem(key, message)


def _int_in(name: str, value: object, low: int, high: int | None = None) -> None:
    ok = isinstance(value, int) and not isinstance(value, bool) and value >= low
    if ok and high is not None and isinstance(value, int):
        ok = value < high
    if not ok:
        span = f">= {low}" if high is None else f"in [{low}, {high})"
        raise ConfigError(f"{name}={value!r} must be an integer {span}")


def _instantiate(node: Any, where: str, _partial_: bool = False, **objects: Any) -> Any:
    """Instantiate ``node``; ``objects`` (a track, a path) are passed to the constructor as they
    are (Hydra would turn them into config nodes); errors become one line naming ``where``."""
    try:
        factory = instantiate(node, _convert_="all", _partial_=True)
        return factory if _partial_ else factory(**objects)
    except Exception as exc:  # noqa: BLE001 - one line naming the node
        cause = exc.__cause__ or exc
        raise ConfigError(f"{where}: {cause}") from None


def _stage_objectives(cfg: DictConfig) -> dict[str, Any]:
    stages = cfg.algo.get("stages") or {}
    if not isinstance(stages, Mapping):
        raise ConfigError(
            f"algo.stages must map stage labels to objectives, e.g. "
            f"{{bc: {{_target_: mpcil.algos.BehaviouralCloning}}}}; got "
            f"{OmegaConf.to_container(stages) if OmegaConf.is_config(stages) else stages!r}"
        )
    from mpcil.algos.stages import check_label

    objectives = {str(k): _instantiate(v, f"algo.stages.{k}") for k, v in stages.items()}
    for label, objective in objectives.items():
        try:
            check_label(label, objective)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
    return objectives


def _window_counts(lengths: list[int], seconds: float, overlap: float, closed_loop: bool) -> int:
    """Windows the data module cuts (:class:`mpcil.algos.datamodule.DemoDataModule`): CL windows
    hold one sample more than their steps."""
    from mpcil.core.vehicle import DT

    steps = int(round(seconds / DT))
    stride = max(1, int(round(steps * (1.0 - overlap))))
    length = steps + 1 if closed_loop else steps
    return sum((n - length) // stride + 1 for n in lengths if n >= length)


def validate(cfg: DictConfig, base_dir: str | os.PathLike | None = None) -> None:
    """Check a composed config; raise :class:`ConfigError` (one line) on the first problem.

    Nothing is trained, solved or recorded: constructors are checked by signature, the cheap
    objects (budget, stage objectives, demonstration source) are built, and the checks that span
    groups are made.

    Args:
        cfg: a composed config.
        base_dir: the launch directory (relative paths of a demonstrations file).

    Raises:
        ConfigError: the first problem, naming the key and what is accepted.
    """
    _validate(cfg, base_dir)


def _validate(
    cfg: DictConfig, base_dir: str | os.PathLike | None = None
) -> tuple[DemoSource, tuple[Track, Track | None]]:
    """:func:`validate`; returns the demonstration source it built, so that :func:`build_row`
    uses the same object (a file source reads its file once per run: the bytes the window
    check parsed are the ones fingerprinted and trained), and the roads
    (:func:`check_roads`)."""
    if "path" in cfg.demos.keys() and OmegaConf.is_missing(cfg.demos, "path"):
        raise ConfigError("demos=file needs demos.path=<CSV or Parquet file> (docs/demos.md)")
    try:
        resolved = _container(cfg)
    except Exception as exc:  # noqa: BLE001 - interpolation errors
        raise ConfigError(f"the config does not resolve: {exc}") from None
    d_la = cfg.lookahead.d_la
    if (
        isinstance(d_la, bool)
        or not isinstance(d_la, (int, float))
        or not math.isfinite(d_la)
        or d_la <= 0
    ):
        raise ConfigError(
            f"lookahead.d_la={d_la!r} must be a finite distance > 0 (m); "
            "e.g. lookahead=d30, lookahead=d9_72 or lookahead.d_la=15"
        )
    problems = check_targets(resolved, injected=INJECTED)
    if problems:  # named by the key the user typed, not the node an interpolation filled
        raw = _container(cfg, resolve=False)
        raise_first([_as_typed(p, raw) for p in problems])
    try:  # the windows fit in one lap of the training road
        lap = round(build_road(cfg.get("track"), "track").length / _speed(), 9)  # as lap_seconds
    except ConfigError:  # a road that does not build is reported by check_roads below
        lap = lap_seconds()
    problems = check_values(resolved, value_rules(lap))
    if problems:
        raw = _container(cfg, resolve=False)
        raise_first([_as_typed(p, raw) for p in problems])
    limits = check_limits(cfg)
    raise_first(check_policy_size(resolved, int(limits["policy_params"])))
    _int_in("seed", cfg.get("seed"), 0, SEED_LIMIT)
    _int_in("threads", cfg.get("threads", 1), 1)
    if cfg.get("row") is not None and not str(cfg.row).strip():
        raise ConfigError("row must be a non-empty label (or null to derive one)")
    policy_cls = _policy_class(cfg)
    chosen = choices_of(cfg)
    policy_name = f"policy={chosen['policy']}"
    action = str(cfg.action.name)
    if action not in ("delta", "delta_rate"):
        raise ConfigError(f"action.name={action!r} is unknown; accepted: delta, delta_rate")
    supported = tuple(getattr(policy_cls, "actions", ("delta", "delta_rate")))
    if action not in supported:
        raise ConfigError(
            f"{policy_name} supports action "
            f"{', '.join(supported)}, not action={action} (delta_rate needs an "
            "MPC policy: policy=mpc or policy=nnmpc)"
        )
    if "backend" in cfg.policy:
        from mpcil.mpc import BACKENDS

        if cfg.policy.backend not in BACKENDS:
            raise ConfigError(
                f"policy.backend={cfg.policy.backend!r} is unknown for "
                f"{policy_name}; accepted: {', '.join(BACKENDS)}"
            )
    if "d_la" in cfg.policy:
        from mpcil.mpc.problem import horizon_for

        rounding = str(OmegaConf.select(cfg, "policy.mpc.horizon_rounding") or "round")
        try:
            horizon_for(float(cfg.policy.d_la), rounding=rounding)
        except ValueError as exc:
            raise ConfigError(f"lookahead.d_la={cfg.policy.d_la!r}: {exc}") from None
    roads = check_roads(cfg)
    objectives = _stage_objectives(cfg)
    if objectives and getattr(policy_cls, "replays_demonstrations", False):
        raise ConfigError(
            f"{policy_name} replays the demonstrations and trains "
            f"nothing, so it takes no training stages (got algo stages "
            f"{', '.join(objectives)}); accepted: algo=none, or experiment=human"
        )
    for name, objective in objectives.items():
        if getattr(objective, "needs_setpoints", False) and not getattr(
            policy_cls, "has_setpoints", False
        ):
            raise ConfigError(
                f"algo stage {name} trains the NN setpoints of policy=nnmpc; "
                f"{policy_name} has none. Accepted for this policy: "
                "bc, sc, bc_sc"
            )
    _instantiate(cfg.budget, "budget")
    plant_cls = locate(str(cfg.plant._target_))
    if getattr(plant_cls, "cheap_to_build", False):
        from mpcil.core.track import Track

        _instantiate(cfg.plant, "plant", track=Track.paper())  # its own range checks
    elif callable(getattr(plant_cls, "check_options", None)):
        # a plant that compiles or settles on construction checks its options alone
        options = {k: v for k, v in _container(cfg.plant).items() if k != "_target_"}
        try:
            plant_cls.check_options(**options)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"plant ({plant_cls.__name__}): {exc}") from None
    windows = _container(cfg.data) if "data" in cfg else {}
    demos = _demos_source(cfg, base_dir, limits)
    trains = bool(objectives) or not getattr(policy_cls, "replays_demonstrations", False)
    if trains and getattr(demos, "source", "") == "file":
        _check_file_windows(demos, windows, roads[0])
    objective = cfg.get("objective") or {}
    if objective.get("direction", "maximize") not in ("maximize", "minimize"):
        raise ConfigError(
            f"objective.direction={objective.get('direction')!r} is unknown; "
            "accepted: maximize, minimize"
        )
    check_findings(cfg)
    check_experiment(cfg)
    return demos, roads


def _speed() -> float:
    from mpcil.core.vehicle import V_X

    return float(V_X)


def build_road(node: Any, where: str) -> Track:
    """The road of a ``track`` group node (``track`` or ``eval_track``).

    Args:
        node: the node (``_target_`` a :class:`mpcil.core.track.Track` constructor), or None for the
            paper's road.
        where: its config key, for messages.

    Returns:
        The :class:`mpcil.core.track.Track`.

    Raises:
        ConfigError: the constructor refused a value (one line naming ``where.<key>``).
    """
    from mpcil.core.track import Track

    if node is None:
        return Track.paper()
    try:
        return instantiate(node, _convert_="all")
    except Exception as exc:  # noqa: BLE001 - one line naming the node
        cause = exc.__cause__ or exc
        text = str(cause)
        key = text.split("=", 1)[0]
        named = key.isidentifier() and key in node
        raise ConfigError(f"{where}.{text}" if named else f"{where}: {text}") from None


def lateral_limit(cfg: DictConfig) -> float:
    """The largest lateral acceleration the car can drive (m/s^2): the tyres' peak friction
    ``mu * gravity`` of the plant node, or of the default Pacejka car for a plant without them.

    Args:
        cfg: a composed config.

    Returns:
        ``mu g`` (m/s^2).
    """
    from mpcil.plants.pacejka import PacejkaParams

    plant = cfg.get("plant") or {}
    default = PacejkaParams()
    mu, g = plant.get("mu", default.mu), plant.get("gravity", default.gravity)
    try:
        return float(mu) * float(g)
    except (TypeError, ValueError):
        return default.mu * default.gravity


def _check_room(length: object, where: str, d_la: float) -> None:
    if isinstance(length, (int, float)) and not isinstance(length, bool) and length <= d_la:
        raise ConfigError(
            f"{where}.length={length:g} m leaves no room for the {d_la:g} m look-ahead "
            f"(lookahead.d_la); accepted: a road longer than the look-ahead"
        )


def check_road(track: Track, where: str, node: Any, d_la: float, a_max: float) -> None:
    """Refuse a road the task cannot be driven on (docs/track.md).

    Args:
        track: the built road.
        where: its config key (``track`` or ``eval_track``).
        node: its config node (for the generator's ``kappa_max``), or None.
        d_la: the look-ahead (m).
        a_max: the largest lateral acceleration of the car (m/s^2, :func:`lateral_limit`).

    Raises:
        ConfigError: one line naming the value and what is accepted: a road no longer than the
            look-ahead, a curvature above ``a_max / v^2`` at the human's speed, or lanes that
            overlap (the road crosses itself).
    """
    import numpy as np

    v = _speed()
    _check_room(track.length, where, d_la)
    limit = a_max / v**2
    bound = (node or {}).get("kappa_max")
    if isinstance(bound, (int, float)) and not isinstance(bound, bool) and bound > limit:
        raise ConfigError(
            f"{where}.kappa_max={bound:g} 1/m is too tight: at {v * 3.6:g} km/h it needs "
            f"{bound * v**2:.3g} m/s^2, above the tyres' peak mu g = {a_max:.3g} m/s^2; "
            f"accepted: a curvature <= {limit:.4g} 1/m (radius >= {1 / limit:.1f} m)"
        )
    kappa = float(np.max(np.abs(track.knots_kappa)))
    if kappa > limit:
        raise ConfigError(
            f"{where}: road {track.name} has a curve of radius {1 / kappa:.1f} m, too tight at "
            f"{v * 3.6:g} km/h ({kappa * v**2:.3g} m/s^2 > mu g = {a_max:.3g} m/s^2); accepted: "
            f"radii >= {1 / limit:.1f} m"
        )
    crossing = track.self_crossing()
    if crossing is not None:
        raise ConfigError(
            f"{where}: road {track.name} crosses itself (its lanes overlap at sigma "
            f"{crossing[0]:.0f} m and {crossing[1]:.0f} m); accepted: a road whose lanes stay "
            f"{track.lane_width:g} m apart: fewer, gentler or shorter curves, or another seed"
        )


def check_roads(cfg: DictConfig) -> tuple[Track, Track | None]:
    """Build and check the training road ``track`` and the held-out road ``eval_track``.

    Args:
        cfg: a composed config.

    Returns:
        ``(track, eval_track)``; the paper's road for a config without ``track``, None for
        ``eval_track: null`` (no held-out evaluation).

    Raises:
        ConfigError: a bad road (:func:`build_road`, :func:`check_road`).
    """
    d_la = float(cfg.lookahead.d_la)
    a_max = lateral_limit(cfg)
    node = cfg.get("track")
    _check_room((node or {}).get("length"), "track", d_la)
    track = build_road(node, "track")
    check_road(track, "track", node, d_la, a_max)
    held = cfg.get(EVAL_TRACK)
    if held is None:
        return track, None
    _check_room(held.get("length"), EVAL_TRACK, d_la)
    heldout = build_road(held, EVAL_TRACK)
    check_road(heldout, EVAL_TRACK, held, d_la, a_max)
    return track, heldout


def check_findings(cfg: DictConfig) -> None:
    """The ``findings`` node (the report's statistics, :class:`mpcil.report.findings_stats.StatsConfig`).

    Args:
        cfg: a composed config.

    Raises:
        ConfigError: one line naming the value and what is accepted.
    """
    from mpcil.report.findings_stats import StatsConfig

    node = cfg.get("findings") if hasattr(cfg, "get") else None
    if node is None:
        return
    if isinstance(node, DictConfig):
        node = OmegaConf.to_container(node, resolve=True)
    if not isinstance(node, dict):
        raise ConfigError(
            f"findings={node!r}: accepted: a mapping of {', '.join(StatsConfig.__dataclass_fields__)}"
        )
    try:
        StatsConfig.from_mapping(node)
    except (TypeError, ValueError) as exc:
        raise ConfigError(str(exc)) from None


def _demos_source(
    cfg: DictConfig, base_dir: str | os.PathLike | None, limits: Mapping[str, float]
) -> Any:
    """The demonstration source of ``cfg`` (a file's path taken from ``base_dir``)."""
    if "path" not in cfg.demos:
        return _instantiate(cfg.demos, "demos", **_limit_objects(cfg.demos, "max_mb", limits))
    return _instantiate(
        cfg.demos,
        "demos",
        path=_resolve_path(cfg.demos.path, base_dir),
        **_limit_objects(cfg.demos, "max_mb", limits),
    )


def resume_key(cfg: DictConfig, base_dir: str | os.PathLike | None = None) -> str:
    """The job's resume key: :func:`mpcil.tracking.config_hash` of the resolved config and of
    what its demonstration source adds (a file's digest), as the job that trains computes it.

    Cheap: no policy, plant or store is touched (a job knows whether it can skip before it
    imports what training needs; :mod:`mpcil.tracking.resume`).

    Args:
        cfg: the composed config (the app's task config, or a composition with its ``hydra``
            node, which the hash leaves out).
        base_dir: the directory a relative ``demos.path`` is taken from.

    Returns:
        The sha256 hex digest.
    """
    from mpcil.demos.file import MAX_MB
    from mpcil.tracking import config_hash

    limits = {"demos_file_mb": MAX_MB, **_given_limits(cfg)}
    demos = _demos_source(cfg, base_dir, limits)
    return config_hash(_container(cfg), demos.fingerprint() or None)


def validate_reused(cfg: DictConfig) -> None:
    """Check only the keys a resume hash leaves out (:data:`mpcil.tracking.HASH_EXCLUDE`).

    For a job whose hash has a FINISHED run, which is reused: every other key holds the values
    a run validated and finished with. ``limits`` are checked as values; what they bound (a
    network's size) is not, since a reused run allocates nothing.

    Args:
        cfg: a composed config.

    Raises:
        ConfigError: one line naming the key and what is accepted.
    """
    from mpcil.tracking import HASH_EXCLUDE

    _given_limits(cfg)
    _int_in("threads", cfg.get("threads", 1), 1)
    objective = cfg.get("objective") or {}
    if objective.get("direction", "maximize") not in ("maximize", "minimize"):
        raise ConfigError(
            f"objective.direction={objective.get('direction')!r} is unknown; "
            "accepted: maximize, minimize"
        )
    outside = {k: v for k, v in _container(cfg).items() if k in HASH_EXCLUDE}
    raise_first(check_values(outside, (_FAILURE_SHARE,)))  # objective.metric: by the reused run
    check_experiment(cfg)


def check_experiment(cfg: DictConfig | Mapping[str, Any]) -> None:
    """``tracking.experiment`` must be a name, not a path: a new experiment's artifacts go to
    ``<artifact root>/<name>`` (:func:`mpcil.tracking.check_experiment_name`).

    Args:
        cfg: a composed config.

    Raises:
        ConfigError: one line naming the value and what is accepted.
    """
    from mpcil.tracking import TrackingError, check_experiment_name

    if not isinstance(cfg, DictConfig):
        cfg = OmegaConf.create(dict(cfg))
    experiment = OmegaConf.select(cfg, "tracking.experiment", default=None)
    if experiment is None and "tracking" not in cfg:
        return  # a config without tracking (a library caller): nothing is recorded
    try:
        check_experiment_name(experiment if experiment is None else str(experiment))
    except TrackingError as exc:
        raise ConfigError(str(exc)) from None


def check_limits(cfg: DictConfig) -> dict[str, float]:
    """The ``limits`` node's values (defaults for absent keys), each checked to be > 0.

    Args:
        cfg: a composed config.

    Returns:
        ``{"demos_file_mb": ..., "policy_params": ...}``.

    Raises:
        ConfigError: an unknown key or a value that is not a positive number (one line).
    """
    from mpcil.demos.file import MAX_MB
    from mpcil.policies.nn import MAX_PARAMS

    return {"demos_file_mb": MAX_MB, "policy_params": MAX_PARAMS, **_given_limits(cfg)}


def _given_limits(cfg: DictConfig | Mapping[str, Any]) -> dict[str, float]:
    """The values the config gives under ``limits``, checked (:func:`check_limits`)."""
    node = cfg.get("limits") if hasattr(cfg, "get") else None
    given = _container(node) if isinstance(node, DictConfig) else dict(node or {})
    unknown = sorted(set(given) - set(LIMITS))
    if unknown:
        raise ConfigError(
            f"limits.{unknown[0]}: no such limit; accepted keys of limits: {', '.join(LIMITS)}"
        )
    values: dict[str, float] = {}
    for key, value in given.items():
        kind, unit = LIMITS[key]
        ok = (
            not isinstance(value, bool)
            and isinstance(value, (int, float))
            and (kind is float or float(value).is_integer())
            and math.isfinite(value)
            and value > 0
        )
        if not ok:
            what = "a number" if kind is float else "an integer"
            raise ConfigError(f"limits.{key}={value!r} must be {what} > 0 ({unit})")
        values[key] = kind(value)
    return values


def _limit_objects(node: Any, name: str, limits: Mapping[str, float]) -> dict[str, Any]:
    """``{name: limit}`` for a node whose target takes ``name`` (the app passes its limits to
    the constructors that check them: ``max_mb`` of a demonstrations file, ``max_params`` of a
    policy network), else ``{}``."""
    key = {"max_mb": "demos_file_mb", "max_params": "policy_params"}[name]
    try:
        parameters = inspect.signature(locate(str(node["_target_"]))).parameters
    except (ConfigError, ImportError, TypeError, ValueError):
        return {}
    return {name: limits[key]} if name in parameters else {}


def _check_file_windows(demos: FileDemos, windows: Mapping[str, float], track: Track) -> None:
    try:
        laps = demos.load(track, None, progress=False).laps
    except (ValueError, OSError) as exc:
        raise ConfigError(str(exc)) from None
    lengths = [len(lap) for lap in laps]
    for kind, seconds in (
        ("OL", windows.get("ol_seconds", 2.0)),
        ("CL", windows.get("cl_seconds", 10.0)),
    ):
        n = _window_counts(
            lengths, float(seconds), float(windows.get("overlap", 0.5)), closed_loop=kind == "CL"
        )
        if n < 2:
            raise ConfigError(
                f"demos.path={demos.path}: laps of {lengths} samples give {n} "
                f"{kind} window(s) of {seconds:g} s; training needs at least 2 "
                f"(record longer laps, or shorten data.{kind.lower()}_seconds)"
            )


def _logged_config(cfg: DictConfig, demos_kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """The resolved config as logged (``config.yaml``): a file's path made absolute, so that
    ``python -m mpcil.recompute`` finds the demonstrations from anywhere."""
    out = _container(cfg)
    out["demos"] = {**out["demos"], **demos_kwargs}
    return out


def _resolve_path(path: Any, base_dir: str | os.PathLike | None) -> str:
    p = Path(str(path)).expanduser()
    return str(p if p.is_absolute() else Path(base_dir or os.getcwd()) / p)


# --------------------------------------------------------------------------- building
def _policy_partial(node: Any, limits: Mapping[str, float]) -> functools.partial:
    """The policy node as a factory ``factory(track=..., demos=...)``, with the limit its
    constructor checks (``max_params``) bound: what the app and :func:`make_policy` build."""
    policy = _instantiate(node, "policy", _partial_=True)
    if not isinstance(policy, functools.partial):
        raise ConfigError("policy: its _target_ must be a class or function that builds a policy")
    limit = _limit_objects(node, "max_params", limits)
    if limit:
        policy = functools.partial(policy.func, *policy.args, **{**policy.keywords, **limit})
    return policy


def build_row(
    cfg: DictConfig,
    base_dir: str | os.PathLike | None = None,
    choices: Mapping[str, str] | None = None,
) -> Row:
    """Validate ``cfg`` and instantiate its row (the policy stays a factory: it is built after the
    demonstrations, which the Human row's policy needs).

    Args:
        cfg: a composed config.
        base_dir: the launch directory (relative paths).
        choices: its group choices (default: :func:`choices_of`).

    Returns:
        The :class:`mpcil.experiment.pipeline.Row` of plain objects.

    Raises:
        ConfigError: what :func:`validate` refuses.
    """
    demos, (track, eval_track) = _validate(cfg, base_dir)
    limits = check_limits(cfg)
    ch = dict(choices or choices_of(cfg))
    plant = _instantiate(cfg.plant, "plant", track=track)
    heldout = None
    if eval_track is not None:
        from mpcil.experiment.heldout import HeldOut

        heldout = HeldOut(eval_track, _instantiate(cfg.plant, "plant", _partial_=True))
    demos_kwargs: dict[str, Any] = (
        {"path": _resolve_path(cfg.demos.path, base_dir)} if "path" in cfg.demos else {}
    )
    return Row(
        name=row_label(cfg, ch),
        policy=_policy_partial(cfg.policy, limits),
        plant=plant,
        demos=demos,
        stages=_stage_objectives(cfg),
        budget=_instantiate(cfg.budget, "budget"),
        windows=_container(cfg.data) if "data" in cfg else {},
        seed=int(cfg.seed),
        params=row_params(cfg, ch),
        config=_logged_config(cfg, demos_kwargs),
        progress=bool(cfg.get("progress", True)),
        track=track,
        max_mpc_failure_share=_failure_share(cfg),
        ceiling=ceiling_of(cfg.get("budget") if hasattr(cfg, "get") else None),
        heldout=heldout,
    )


def ceiling_of(budget: Mapping[str, Any] | None) -> dict[str, int]:
    """The noise ceiling's sizes from a budget node (``budget.ceiling_laps``,
    ``budget.ceiling_drivers``).

    Args:
        budget: the budget node, or None; a budget without them (a run's config from before
            them) takes :data:`CEILING_DEFAULTS`.

    Returns:
        ``{"laps": n, "drivers": k}``.
    """
    node = budget if budget is not None else {}
    return {
        "laps": int(node.get("ceiling_laps", CEILING_DEFAULTS["laps"])),
        "drivers": int(node.get("ceiling_drivers", CEILING_DEFAULTS["drivers"])),
    }


def _failure_share(cfg: DictConfig) -> float | None:
    """``tracking.max_mpc_failure_share`` (default 5 %; null: no limit)."""
    from mpcil.experiment.pipeline import MAX_MPC_FAILURE_SHARE

    node = cfg.get("tracking") if hasattr(cfg, "get") else None
    if node is None or "max_mpc_failure_share" not in node:
        return MAX_MPC_FAILURE_SHARE
    value = node.get("max_mpc_failure_share")
    return None if value is None else float(value)
