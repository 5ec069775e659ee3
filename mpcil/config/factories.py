"""One policy or plant built from the same config node as the app's (one construction path).

:func:`make_policy` (and its factory form :func:`policy_factory`) and :func:`plant_factory`
compose the option as the app composes it (:func:`mpcil.config.preflight.compose_job`), so the
object has a run's values: its YAML's, changed where asked, checked by the same rules.
"""

from __future__ import annotations

import copy
import functools
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, cast

from omegaconf import OmegaConf

from mpcil.config.build import (
    INJECTED,
    _container,
    _instantiate,
    _policy_partial,
    check_limits,
    policy_rules,
)
from mpcil.config.check import (
    ConfigError,
    check_policy_size,
    check_targets,
    check_values,
    raise_first,
)
from mpcil.config.preflight import compose_job
from mpcil.experiment.records import call_with

if TYPE_CHECKING:
    from mpcil.core.track import Track
    from mpcil.demos.base import Demonstrations
    from mpcil.policies.base import Policy

__all__ = ["make_policy", "plant_factory", "policy_factory"]


def plant_factory(option: str) -> tuple[functools.partial, list[str]]:
    """The plant of the app's ``plant=<option>``: a factory ``factory(track=..., **params)``
    and the keys of its config node (``params`` override them).

    The option is composed as the app composes it (:func:`mpcil.config.preflight.compose_job`), so
    every option on the config search path is one: mpcil's, a plugin package's (a Hydra
    search-path plugin) and a ``hydra.searchpath`` directory's alike.

    Args:
        option: an option of the ``plant`` group, e.g. ``pacejka``.

    Returns:
        ``(factory, keys)``: the partial of the plant's class with the node's values, and the
        node's keys (``_target_`` aside).

    Raises:
        ConfigError: no such option (one line naming the options there are), or a node that
            does not build.
    """
    cfg = compose_job([f"plant={option}"])
    factory = _instantiate(cfg.plant, "plant", _partial_=True)
    if not isinstance(factory, functools.partial):
        raise ConfigError(f"plant={option}: its _target_ must be a class that builds a plant")
    return factory, [str(k) for k in cfg.plant if k != "_target_"]


def policy_factory(
    option: str,
    action: str = "delta",
    root: Mapping[str, Any] | None = None,
    values: Mapping[str, Any] | None = None,
) -> functools.partial:
    """The policy of the app's ``policy=<option> action=<action>``, as a factory
    ``factory(track=..., demos=...)``: the config node the app builds, changed where asked.

    The option is composed as the app composes it (:func:`mpcil.config.preflight.compose_job`, so a
    plugin package's option is one too), ``root`` is set before the node's interpolations
    resolve (``policy.seed: ${seed}``), ``values`` are merged into the resolved node, and the
    result is checked like a run's (:func:`mpcil.config.check.check_targets`, the value rules,
    the size limit) before it is instantiated.

    Args:
        option: an option of the ``policy`` group, e.g. ``nnmpc``.
        action: the option of the ``action`` group (``delta``, ``delta_rate``).
        root: config values by dotted key, e.g. ``{"seed": 3, "lookahead.d_la": 9.72}``.
        values: keys of the policy node and their values, e.g. ``{"lr": 1e-3}``; a mapping
            value is merged key by key into the node's (``{"mpc": {"qp": {"engine": "c"}}}``).

    Returns:
        The partial of the policy's class with the node's values.

    Raises:
        ConfigError: no such option, a key the node does not have, or a value out of range
            (one line naming the key and what is accepted).
    """
    cfg = compose_job([f"policy={option}", f"action={action}"])
    if root:
        cfg = copy.deepcopy(cfg)  # the composition is shared (read-only): change a copy
        OmegaConf.set_readonly(cfg, False)
        for key, value in root.items():
            if OmegaConf.select(cfg, key, default=_ABSENT) is _ABSENT:
                raise ConfigError(f"{key}: no such config key")
            OmegaConf.update(cfg, key, value, merge=False)
    node = _merged(_container(cfg.policy), dict(values or {}), "policy")
    checked = {"policy": node}
    raise_first(check_targets(checked, injected=INJECTED))
    raise_first(check_values(checked, policy_rules()))
    limits = check_limits(cfg)
    raise_first(check_policy_size(checked, int(limits["policy_params"])))
    return _policy_partial(node, limits)


_ABSENT = object()


def _merged(node: dict[str, Any], values: Mapping[str, Any], path: str) -> dict[str, Any]:
    """``node`` with ``values`` set, mappings merged key by key; a key ``node`` lacks is an
    error naming the keys it has."""
    out = dict(node)
    for key, value in values.items():
        if key not in out:
            keys = ", ".join(k for k in out if k != "_target_")
            raise ConfigError(f"{path}.{key}: no such key; accepted keys of {path}: {keys}")
        if isinstance(value, Mapping) and isinstance(out[key], Mapping):
            out[key] = _merged(dict(out[key]), value, f"{path}.{key}")
        else:
            out[key] = list(value) if isinstance(value, tuple) else value
    return out


def make_policy(
    kind: str,
    track: Track,
    action: str = "delta",
    d_la: float | None = None,
    backend: str | None = None,
    lr: float | None = None,
    seed: int | None = None,
    demos: Demonstrations | None = None,
    mpc_lr: float | None = None,
    hidden: tuple[int, ...] | None = None,
    **mpc_options: Any,
) -> Policy:
    """Build the policy of ``policy=<kind>`` from its config node, as the app does (paper sec.
    4.5: NN, MPC or the hierarchical NN-MPC of sec. 3.3; or the Human replay).

    Every default is the config's (``conf/policy/<kind>.yaml``, ``conf/mpc/paper.yaml``, the
    top-level ``seed`` and ``lookahead``); an argument left at None keeps it. This is the
    Python spelling of ``policy=<kind> action=<action> lookahead.d_la=<d_la> seed=<seed>
    policy.lr=<lr> ...`` (:func:`policy_factory`).

    Args:
        kind: an option of the ``policy`` group: ``nn``, ``mpc``, ``nnmpc``, ``human`` or an
            installed plugin's.
        track: the road (features and the MPC's curvature).
        action: ``delta`` or ``delta_rate`` (``nn`` accepts only ``delta``).
        d_la: MPC look-ahead (m), ``lookahead.d_la``; policies without an MPC ignore it.
        backend: ``policy.backend``, ``qp`` or ``casadi`` (policies with an MPC).
        lr: ``policy.lr``, the Adam learning rate of the main parameters.
        seed: the config's ``seed`` (the network's initialisation).
        demos: the demonstrations (``human`` only).
        mpc_lr: ``policy.mpc_lr`` (``nnmpc``: the learning rate of log W_u).
        hidden: ``policy.hidden``, the network's hidden layer sizes.
        **mpc_options: keys of the ``policy.mpc`` node: the problem's (``lane_penalty_l1``,
            ``limits``, ..., ``params`` for ``vehicle``) and, for any other name, the
            backend's (``engine=...`` is ``policy.mpc.qp.engine`` with ``backend="qp"``).

    Returns:
        The policy, a :class:`mpcil.policies.Policy` (a LightningModule, float64).

    Raises:
        ConfigError: an unknown kind or key, a value out of range (one line).
        ValueError: what the policy's constructor refuses (an action it does not support).
    """

    root: dict[str, Any] = {}
    if d_la is not None:
        root["lookahead.d_la"] = float(d_la)
    if seed is not None:
        root["seed"] = int(seed)
    given = {"backend": backend, "lr": lr, "mpc_lr": mpc_lr, "hidden": hidden}
    values: dict[str, Any] = {k: v for k, v in given.items() if v is not None}
    if mpc_options:
        values["mpc"] = _mpc_values(kind, backend, mpc_options)
    factory = policy_factory(kind, action, root, values)
    return cast("Policy", call_with(factory, track=track, demos=demos))


def _mpc_values(kind: str, backend: str | None, options: Mapping[str, Any]) -> dict[str, Any]:
    """Loose MPC layer options as keys of the ``policy.mpc`` node: the problem's at the top
    (``params`` is ``vehicle``), the others under the backend's name."""
    from mpcil.policies.base import PROBLEM_KEYS

    node: dict[str, Any] = {}
    rest: dict[str, Any] = {}
    for key, value in options.items():
        if key in PROBLEM_KEYS:
            node[key] = value
        elif key == "params":
            node["vehicle"] = value
        else:
            rest[key] = value
    if rest:
        if backend is None:
            node_of = compose_job([f"policy={kind}"]).policy
            if "backend" not in node_of:
                raise ConfigError(f"policy={kind} takes no MPC options, got {sorted(options)}")
            backend = str(node_of.backend)
        node[backend] = rest
    return node
