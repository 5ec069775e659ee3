"""Check a config's ``_target_`` nodes against the constructors they name, before anything runs.

Every option of the groups ``policy``, ``plant``, ``demos``, ``budget`` and every stage of
``algo`` is a node ``{_target_: some.Class, key: value, ...}`` that the app instantiates. The
schema of such a node *is* its target's signature: the keys are the constructor's keyword
parameters, their types its annotations. So a plugin's plant or policy is validated exactly like
mpcil's own, with nothing to register. A constructor that takes ``**fields`` names the dataclass
those fields fill in as ``config_schema`` (e.g. :class:`mpcil.plants.PacejkaPlant`).

    problems = check_targets(config_dict)      # [] when every node is valid
    raise_first(problems)                      # ConfigError naming the key and what is accepted

Plain Python and OmegaConf-free: the input is a resolved config as nested dicts and lists.
"""

from __future__ import annotations

import dataclasses
import difflib
import fnmatch
import importlib
import inspect
import math
import types
import typing
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, TypeGuard

__all__ = [
    "ConfigError",
    "Problem",
    "Rule",
    "check_targets",
    "check_values",
    "did_you_mean",
    "locate",
    "raise_first",
    "target_fields",
]

HYDRA_KEYS = ("_target_", "_partial_", "_convert_", "_recursive_", "_args_")


class ConfigError(ValueError):
    """An impossible configuration; the message names the key, the value and what is accepted."""


@dataclass(frozen=True)
class Problem:
    """One invalid key of a config: where it is and what is wrong."""

    path: str
    message: str

    def __str__(self) -> str:
        return f"{self.path}: {self.message}" if self.path else self.message


def locate(dotted: str) -> Any:
    """The object a ``_target_`` names (``pkg.module.Name`` or ``pkg.module.Class.attr``).

    Args:
        dotted: the dotted path.

    Returns:
        The class, function or attribute.

    Raises:
        ConfigError: an empty path, or nothing importable by that name.
        ModuleNotFoundError: the module exists but imports something missing.
    """
    if not isinstance(dotted, str) or not dotted.strip():
        raise ConfigError(
            f"_target_={dotted!r} must be a dotted path such as mpcil.plants.PacejkaPlant"
        )
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj: Any = importlib.import_module(".".join(parts[:cut]))
        except ModuleNotFoundError as exc:
            if exc.name and not ".".join(parts[:cut]).startswith(exc.name):
                raise  # the module exists but imports something missing: say that
            continue
        try:
            for attr in parts[cut:]:
                obj = getattr(obj, attr)
        except AttributeError:
            break
        return obj
    raise ConfigError(
        f"_target_={dotted}: cannot import it (is the package that provides it installed?)"
    )


def _callable_of(target: Any) -> Callable[..., Any]:
    return target.__init__ if inspect.isclass(target) else target


def _hints(target: Any) -> dict[str, Any]:
    fn = _callable_of(target)
    try:
        return typing.get_type_hints(fn)
    except Exception:  # noqa: BLE001 - an unresolvable annotation only loses type checks
        return {}


def target_fields(target: Any, injected: Iterable[str] = ()) -> tuple[dict[str, Any], bool]:
    """Accepted keys of a node for ``target``.

    ``**kwargs`` adds the fields of ``target.config_schema`` when it is a dataclass, else makes the
    node open-ended (any key accepted).

    Args:
        target: the class or function a ``_target_`` names.
        injected: the arguments the app passes itself (``track``, ``demos``); they are not config
            keys.

    Returns:
        ``(fields, open_ended)``: key -> annotation (``Any`` where there is none), and whether any
        other key is accepted too.
    """
    sig = inspect.signature(_callable_of(target))
    hints = _hints(target)
    skip = {"self", *injected}
    fields: dict[str, Any] = {}
    open_ended = False
    for name, p in sig.parameters.items():
        if name in skip or p.kind is p.VAR_POSITIONAL:
            continue
        if p.kind is p.VAR_KEYWORD:
            schema = getattr(target, "config_schema", None)
            if schema is not None and dataclasses.is_dataclass(schema):
                schema_hints = typing.get_type_hints(schema)
                for f in dataclasses.fields(schema):
                    fields.setdefault(f.name, schema_hints.get(f.name, Any))
            else:
                open_ended = True
            continue
        fields[name] = hints.get(name, Any)
    return fields, open_ended


# --------------------------------------------------------------------------- types
def _type_name(tp: Any) -> str:
    if tp is type(None):
        return "null"
    if isinstance(tp, type):
        return {
            "float": "a number",
            "int": "an integer",
            "bool": "true or false",
            "str": "a string",
        }.get(tp.__name__, tp.__name__)
    return str(tp).replace("typing.", "")


def _matches(value: Any, tp: Any) -> bool | None:
    """Does ``value`` fit annotation ``tp``? None when the annotation says too little to tell."""
    if tp is Any or tp is inspect.Parameter.empty:
        return None
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        results = [_matches(value, a) for a in typing.get_args(tp)]
        if any(r is True for r in results):
            return True
        return None if any(r is None for r in results) else False
    if origin is typing.Literal:
        return value in typing.get_args(tp)
    if tp is type(None):
        return value is None
    if tp is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if tp is bool:
        return isinstance(value, bool)
    if tp is str:
        return isinstance(value, str)
    if origin in (tuple, list, Sequence, typing.Sequence) or tp in (tuple, list):
        if not isinstance(value, (list, tuple)):
            return False
        args = [a for a in typing.get_args(tp) if a is not Ellipsis]
        if len(args) == 1:
            inner = [_matches(v, args[0]) for v in value]
            return False if any(r is False for r in inner) else True
        return True
    if origin in (dict, Mapping, typing.Mapping) or tp in (dict, Mapping):
        return isinstance(value, Mapping)
    return None  # a class (e.g. a dataclass or a Track): the constructor checks it


def did_you_mean(word: str, candidates: Iterable[str], prefix: str = "") -> str:
    """The close matches of ``word`` among ``candidates`` for a message.

    Args:
        word: what the user typed (a key, an option, a value).
        candidates: what is accepted.
        prefix: put before each match shown (e.g. the node's path ``plant.``).

    Returns:
        `` (did you mean a or b?)`` (:func:`difflib.get_close_matches`, at most 3), or ``""``
        if none is close.
    """
    close = difflib.get_close_matches(word, sorted(set(candidates)), n=3, cutoff=0.6)
    return f" (did you mean {' or '.join(prefix + c for c in close)}?)" if close else ""


def _describe(fields: Mapping[str, Any]) -> str:
    return ", ".join(fields) if fields else "(no keys)"


# --------------------------------------------------------------------------- walk
def check_node(node: Mapping[str, Any], path: str, injected: Iterable[str] = ()) -> list[Problem]:
    """Problems of one ``_target_`` node (and of the target nodes nested in it): an unknown key
    (with a "did you mean"), a value of the wrong type, a target that does not import.

    Args:
        node: the node, resolved.
        path: its dotted path (for the messages).
        injected: arguments the app passes itself.

    Returns:
        The problems, empty for a good node.
    """
    try:
        target = locate(node["_target_"])
    except ConfigError as exc:
        return [Problem(path, str(exc))]
    except ImportError as exc:
        return [Problem(path, f"_target_={node['_target_']}: importing it failed: {exc}")]
    name = node["_target_"]
    try:
        fields, open_ended = target_fields(target, injected)
    except (TypeError, ValueError):
        return [Problem(path, f"_target_={name} is not callable with keyword arguments")]
    problems: list[Problem] = []
    for key, value in node.items():
        if key in HYDRA_KEYS:
            continue
        where = f"{path}.{key}" if path else key
        if key not in fields:
            if not open_ended:
                close = did_you_mean(str(key), fields)
                problems.append(
                    Problem(where, f"unknown key for {name}{close}; accepted: {_describe(fields)}")
                )
            continue
        ok = _matches(value, fields[key])
        if ok is False:
            problems.append(
                Problem(
                    where,
                    f"{value!r} is not {_type_name(fields[key])} "
                    f"(expected {_type_name(fields[key])})",
                )
            )
    problems.extend(check_targets({k: v for k, v in node.items() if k not in HYDRA_KEYS}, path))
    return problems


def check_targets(
    config: Any, path: str = "", injected: Mapping[str, Iterable[str]] | None = None
) -> list[Problem]:
    """Problems of every ``_target_`` node inside ``config`` (nested dicts and lists).

    Args:
        config: a resolved config (``OmegaConf.to_container(cfg, resolve=True)``).
        path: the dotted path of ``config`` itself (for the messages).
        injected: per top-level key, the constructor arguments the app supplies (e.g.
            ``{"policy": ("track", "demos")}``); they are not expected in the config.

    Returns:
        The problems of every node (:func:`check_node`), empty for a good config.
    """
    injected = injected or {}
    problems: list[Problem] = []
    if isinstance(config, Mapping):
        if "_target_" in config and path:
            top = path.split(".")[0]
            return check_node(config, path, injected.get(top, ()))
        for key, value in config.items():
            sub = f"{path}.{key}" if path else str(key)
            top = sub.split(".")[0]
            if isinstance(value, Mapping) and "_target_" in value:
                problems.extend(check_node(value, sub, injected.get(top, ())))
            elif isinstance(value, (Mapping, list)):
                problems.extend(check_targets(value, sub, injected))
    elif isinstance(config, list):
        for i, value in enumerate(config):
            problems.extend(check_targets(value, f"{path}.{i}", injected))
    return problems


def check_policy_size(
    config: Mapping[str, Any], max_params: int, key: str = "limits.policy_params"
) -> list[Problem]:
    """The policy network's size against ``max_params``, before anything is allocated.

    A policy class that can say how many trainable parameters its config values give defines
    ``parameter_count(**node)`` (a classmethod; :class:`mpcil.policies.NNPolicy`); others are
    not checked.

    Args:
        config: a resolved config (its ``policy`` node).
        max_params: most trainable parameters accepted.
        key: the config key of the limit, named in the message.

    Returns:
        One problem (at ``policy.hidden`` when the node has it) naming the value, the count,
        the limit and ``key``; or none.
    """
    node = config.get("policy")
    if not isinstance(node, Mapping) or "_target_" not in node:
        return []
    try:
        count = getattr(locate(node["_target_"]), "parameter_count", None)
    except (ConfigError, ImportError):
        return []  # reported by check_targets
    if not callable(count):
        return []
    path = "policy.hidden" if "hidden" in node else "policy"
    shown = node.get("hidden")
    if isinstance(shown, (list, tuple)) and len(shown) > 8:
        shown = f"[{shown[0]}, ... ({len(shown)} layers)]"
    try:
        n = int(count(**{k: v for k, v in node.items() if k not in HYDRA_KEYS}))
    except (TypeError, ValueError) as exc:
        return [Problem(path, str(exc))]
    if n <= max_params:
        return []
    return [
        Problem(
            path,
            f"{shown} gives a policy of {n:,} trainable parameters ({8 * n / 1e9:.3g} GB of "
            f"float64 weights, several times that to train), over the limit {key}={max_params}; "
            f"accepted: at most {max_params:,} (raise the limit with {key}=<count>)",
        )
    ]


# --------------------------------------------------------------------------- value ranges
@dataclass(frozen=True)
class Rule:
    """The accepted range of the config values whose dotted keys match ``pattern``.

    Attributes:
        pattern: an :func:`fnmatch.fnmatchcase` pattern of dotted keys (``policy.mpc.limits.*``).
        check: True when a value is accepted.
        accepted: what is accepted, for the message (``a finite number > 0``).
        refused: what a refused value is, for the message.
    """

    pattern: str
    check: Callable[[object], bool]
    accepted: str
    refused: str = "is out of range"


def is_number(value: object) -> TypeGuard[int | float]:
    """A finite int or float (not a bool).

    Args:
        value: any config value.

    Returns:
        True for a finite number.
    """
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def number_in(
    low: float | None = None,
    high: float | None = None,
    low_open: bool = True,
    high_open: bool = False,
    nullable: bool = False,
) -> Callable[[object], bool]:
    """A check: a finite number in the interval ``(low, high]`` (open / closed as told).

    Args:
        low: lower bound (None: none).
        high: upper bound (None: none).
        low_open: ``low`` itself is refused.
        high_open: ``high`` itself is refused.
        nullable: None (``null``) is accepted too.

    Returns:
        The check, True for an accepted value.
    """

    def check(value: object) -> bool:
        if value is None:
            return nullable
        if not is_number(value):
            return False
        if low is not None and (value <= low if low_open else value < low):
            return False
        return not (high is not None and (value >= high if high_open else value > high))

    return check


def integer_at_least(low: int) -> Callable[[object], bool]:
    """A check: an int (not a bool) >= ``low``.

    Args:
        low: the smallest accepted value.

    Returns:
        The check, True for an accepted value.
    """
    return lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= low


def one_of(choices: Iterable[object]) -> Callable[[object], bool]:
    """A check: one of ``choices`` (a string or number).

    Args:
        choices: the accepted values.

    Returns:
        The check, True for an accepted value.
    """
    accepted = tuple(choices)
    return lambda v: isinstance(v, (str, int, float)) and v in accepted


def _flat(config: Any, path: str = "") -> Iterable[tuple[str, Any]]:
    if isinstance(config, Mapping):
        for key, value in config.items():
            yield from _flat(value, f"{path}.{key}" if path else str(key))
    else:
        yield path, config


def check_values(config: Mapping[str, Any], rules: Sequence[Rule]) -> list[Problem]:
    """The values of ``config`` outside the range of the first rule their key matches.

    Args:
        config: a resolved config (nested dicts; lists are values).
        rules: the table of rules, the first match of a key deciding.

    Returns:
        One problem per refused value, naming the key, the value and what is accepted.
    """
    problems: list[Problem] = []
    for key, value in _flat(config):
        rule = next((r for r in rules if fnmatch.fnmatchcase(key, r.pattern)), None)
        if rule is not None and not rule.check(value):
            problems.append(Problem(key, f"{value!r} {rule.refused}; accepted: {rule.accepted}"))
    return problems


def raise_first(problems: Sequence[Problem], context: str = "") -> None:
    """Raise :class:`ConfigError` for the first problem (the rest are counted).

    Args:
        problems: the problems found.
        context: a prefix of the message (e.g. the command line's job).

    Raises:
        ConfigError: ``problems`` is not empty.
    """
    if not problems:
        return
    more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
    prefix = f"{context}: " if context else ""
    raise ConfigError(f"{prefix}{problems[0]}{more}")
