"""A policy's numpy step: its fast path through the recorded forward loop of state cloning.

State cloning (paper sec. 3.4) rolls a policy out on the black-box plant for T steps and then
backpropagates through time with the MPC model's Jacobians (paper eq. 4). The forward loop
builds no autograd graph, so a policy may step it in numpy (and C) instead of torch: its
:meth:`mpcil.policies.Policy.numpy_step` returns a :class:`NumpyStep`, or None to be called as
``policy(s)`` every step. The rollout (:mod:`mpcil.sim.rollout`) knows no policy class: it asks for
the step, calls it once per time step, and in the backward lets it replay the policy on all
visited states at once where :meth:`NumpyStep.replays`.

This module holds the contract (:class:`NumpyStep`), what the steps of the two policies with a
network share (:class:`FeatureStep`: chi recorded per step, its C VJP in the backward), and the
caches of their compiled parts (:func:`compiled_mlp`, :func:`compiled_features`), kept here and
not on the policy so that a policy stays picklable.
"""

from __future__ import annotations

import weakref
from abc import ABC, abstractmethod
from typing import TYPE_CHECKING

import numpy as np
import torch

from mpcil.core.track import Track
from mpcil.policies.base import Policy

if TYPE_CHECKING:
    from mpcil.core.features_c import CompiledFeatures
    from mpcil.policies.mlp_c import CompiledMLP


class NumpyStep(ABC):
    """One step ``s_t -> a_t`` of a policy in the recorded forward loop (paper sec. 3.4).

    The rollout calls the step once per time step on the states of the whole batch and
    applies what it returns to the plant; it must be the numbers of ``policy(s)`` to rounding
    (the built-in steps are checked against the torch loop in
    ``tests/test_rollout_numpy_step.py``). A policy with an MPC solves through the recorder it
    was given (``mpc.record(s, theta)``), which keeps the gradient rows the backward replays.

    The backward (paper eq. 4) needs ``u = policy(S)`` on all visited states ``S`` with its
    graph to the parameters, and ``K = d u / d s`` there. By default the rollout calls the
    policy on ``S`` for both (:meth:`replays` is False); a step that recorded what it computed
    (the features chi of every step, :class:`FeatureStep`) may instead return both from
    :meth:`replay`.

    Args:
        policy: the policy the step computes.
        batch: samples per step (the rows of every ``s``).
    """

    path: str = "numpy"
    """What computes the step, e.g. ``C features, C network`` (the bench reports it)."""

    def __init__(self, policy: Policy, batch: int) -> None:
        self.policy, self.batch = policy, batch
        self.shape = (batch, policy.nx)
        self.plain_check = type(policy).check_states is Policy.check_states  # a shape check

    @abstractmethod
    def __call__(self, s: np.ndarray) -> np.ndarray:
        """The policy's actions at ``s``.

        Args:
            s: the policy states of the batch (B, nx), float64, C-contiguous; the rollout
                keeps them (copy what you record).

        Returns:
            The actions ``a_t`` (B, 1), float64.

        Raises:
            ValueError: where ``policy(s)`` would (:meth:`check`, a non-finite MPC input).
        """

    def check(self, s: np.ndarray) -> None:
        """The policy's check of the states, skipped where it is the base class's shape check
        and ``s`` has the step's shape.

        Args:
            s: the states of one step (B, nx).

        Raises:
            ValueError: from :meth:`mpcil.policies.Policy.check_states`.
        """
        if not (self.plain_check and s.shape == self.shape):
            self.policy.check_states(torch.from_numpy(s))

    def replays(self) -> bool:
        """Can :meth:`replay` stand in for the policy in the backward?

        Returns:
            False here: the rollout calls the policy on all visited states.
        """
        return False

    def replay(self, states: torch.Tensor) -> tuple[torch.Tensor, np.ndarray]:
        """The backward's first step on all visited ``states`` (paper eq. 4): the actions on the
        graph to the policy's parameters and their Jacobian in the states.

        Called once, with the policy's recorder (if any) in replay mode, where :meth:`replays`.

        Args:
            states: the visited states ``S`` (T*B, nx), time-major, requiring grad.

        Returns:
            ``(u, K)``: ``u = policy(S)`` (T*B, 1) with its graph to the parameters, and
            ``K = d sum(u) / d S`` (T*B, nx) as autograd computes it.

        Raises:
            NotImplementedError: the step does not replay.
        """
        raise NotImplementedError(f"{type(self).__name__} does not replay")


class FeatureStep(NumpyStep):
    """What the numpy steps of the two policies with a network share (paper sec. 4.5): the
    check of the states, chi of every step kept for the backward's replay, and the features'
    part of ``K = d u / d s`` there, from the C VJP
    (:meth:`mpcil.core.features_c.CompiledFeatures.vjp`, used where :meth:`replays`).

    Args:
        policy: the policy (its ``nx`` columns, its ``check_states``).
        feats: the compiled features of the policy's road, or None (numpy features; no replay).
        batch: samples per step.
    """

    def __init__(self, policy: Policy, feats: CompiledFeatures | None, batch: int) -> None:
        super().__init__(policy, batch)
        self.compiled_features = feats
        self.chis: list[np.ndarray] = []

    def replays(self) -> bool:
        """Can the step's ``replay`` stand in for the policy in the backward (the features'
        VJP in C equals autograd's)?

        Returns:
            True with compiled features whose VJP agrees with torch, once a step has run.
        """
        feats = self.compiled_features
        return feats is not None and bool(self.chis) and feats.vjp_agrees_with_torch()

    def recorded_chi(self, dtype: torch.dtype) -> torch.Tensor:
        """chi of all steps, as the forward computed it: the leaf of the replay.

        Args:
            dtype: the dtype of the replay.

        Returns:
            chi (T*B, 9), time-major, requiring grad.
        """
        return torch.from_numpy(np.concatenate(self.chis)).to(dtype).requires_grad_(True)

    def features_vjp(self, states: torch.Tensor, g_chi: torch.Tensor) -> np.ndarray:
        """``d sum(g_chi * chi(states)) / d states``: the C VJP in the columns chi reads
        (sigma, d, phi), zero in the others. Autograd adds ``0.0`` to every column on top (it
        sums the zero-filled gradients of the features' two slices of ``states``).

        Args:
            states: the visited states (T*B, nx).
            g_chi: the gradient of chi (T*B, 9).

        Returns:
            The gradient of the states (T*B, nx).
        """
        feats = self.compiled_features
        assert feats is not None  # only where replays()
        s_np = states.detach().numpy()
        out = np.zeros(s_np.shape)
        out[:, 2:5] = feats.vjp(s_np, g_chi.numpy())
        return out


def runs_in_numpy(policy: Policy) -> bool:
    """Are the policy's parameters float64 on the CPU, the precondition of every built-in step?

    Args:
        policy: the policy.

    Returns:
        True where a numpy step computes its numbers.
    """
    return policy.param_dtype == torch.float64 and policy.device.type == "cpu"


_COMPILED_NETS: weakref.WeakKeyDictionary[object, CompiledMLP] = weakref.WeakKeyDictionary()


def compiled_mlp(
    owner: object, net: torch.nn.Module, out_scale: float | np.ndarray, batch: int
) -> CompiledMLP | None:
    """The C evaluator of ``out_scale * net`` (:class:`mpcil.policies.mlp_c.CompiledMLP`), kept per
    ``owner`` (one network each; weakly, the owner is not kept alive) and rebuilt when the
    network's tensors or the scale change.

    Args:
        owner: the object the evaluator is cached for (the policy).
        net: a :class:`mpcil.policies.nn.MLP`.
        out_scale: the output scale, a float or an array with one value per output.
        batch: samples per call (the check against torch is per batch size).

    Returns:
        The :class:`mpcil.policies.mlp_c.CompiledMLP`, or None without the library or where it does
        not agree with torch.
    """
    from mpcil.policies import mlp_c

    if not mlp_c.available():
        return None
    compiled = _COMPILED_NETS.get(owner)
    if (
        compiled is None
        or not compiled.bound_to(net)
        or not np.array_equal(compiled.scale, out_scale)
    ):
        try:
            compiled = mlp_c.CompiledMLP(net, out_scale)
        except ValueError:
            return None
        _COMPILED_NETS[owner] = compiled
    return compiled if compiled.agrees_with_torch(batch) else None


_COMPILED_FEATURES: dict[tuple[int, int], tuple[Track, CompiledFeatures | None]] = {}


def compiled_features(track: Track, nx: int) -> CompiledFeatures | None:
    """The C features of ``track`` for ``nx``-column states (built once per road).

    Args:
        track: the road.
        nx: columns of the states.

    Returns:
        The :class:`mpcil.core.features_c.CompiledFeatures`, or None where the C code does not take
        the road.
    """
    from mpcil.core.features_c import CompiledFeatures

    key = (id(track), nx)
    hit = _COMPILED_FEATURES.get(key)
    if hit is None or hit[0] is not track:
        if len(_COMPILED_FEATURES) > 64:
            _COMPILED_FEATURES.clear()
        try:
            compiled: CompiledFeatures | None = CompiledFeatures(track, nx)
        except ValueError:
            compiled = None
        hit = _COMPILED_FEATURES[key] = (track, compiled)
    return hit[1]
