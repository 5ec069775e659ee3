"""``algo=dagger``: dataset aggregation with the synthetic human as the labeller (beyond the paper).

DAgger (Ross, Gordon & Bagnell 2011, Algorithm 3.1), after the BC stage as the warm start
(iteration 0: the human's own OL windows, on which BC has trained):

    for i = 1 .. K:
        pi_i = beta_i * human + (1 - beta_i) * policy      (mixed per 0.1 s step)
        roll pi_i out on the plant from the start states of the CL training windows
        label every visited state with the human's action there (mpcil.human.shadow)
        D <- D + {(s, a_human(s))}
        retrain the policy on D with the BC loss (warm-started from pi_{i-1})

``beta_i = beta0 * beta_decay ** (i - 1)``; the default ``beta0 = 0`` is Ross et al.'s
``beta_i = I(i = 1)`` with their first iteration being the BC stage. The label is the driver's
noise-free commanded road-wheel angle with its memory propagated along the rollout
(:class:`mpcil.human.shadow.ShadowDriver`, where the choice is argued); for ``action=delta_rate``
the label is the rate that takes the car's steering angle at ``t`` to the driver's at ``t + 1``,
which on the driver's own states is the finite-difference rate of the demonstrations.

Sizes come from the budget (``dagger_iterations``, ``dagger_epochs``, ``dagger_steps``,
``dagger_windows``); the count of human labels is logged as ``dagger/labels``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch.utils.data import DataLoader

from mpcil.algos.bc import BehaviouralCloning
from mpcil.core.vehicle import DT
from mpcil.plants.base import Plant

if TYPE_CHECKING:
    from lightning.pytorch.loggers import Logger

    from mpcil.algos.datamodule import DemoDataModule
    from mpcil.algos.stages import Budget
    from mpcil.core.trajectory import Trajectory
    from mpcil.human.driver import HumanDriver
    from mpcil.policies.base import Policy

RNG_STREAM = 9
"""Second seed word of DAgger's generator (window draws, mixture), beside the training seed."""


class AggregateBC(BehaviouralCloning):
    """The BC loss on the aggregated dataset, logged as ``dagger/train_loss`` and
    ``dagger/val_loss`` (validation: the human's held-out OL windows, as for BC)."""

    name = "dagger"


@dataclass
class Labelled:
    """States a rollout visited and the human's labels there.

    ``states`` (B, T, nx) canonical states at ``t = 0 .. T-1``; ``labels`` (B, T) the human's
    action (``delta`` or ``delta_rate``); ``expert`` (B, T) whether the human drove the step;
    ``valid`` (B,) the rollout stayed finite.
    """

    states: np.ndarray
    labels: np.ndarray
    expert: np.ndarray
    valid: np.ndarray

    def pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """The valid (state, label) pairs, flattened.

        Returns:
            ``(states, labels)`` of shapes (N, nx) and (N,), the samples of rollouts that stayed
            finite.
        """
        s, a = self.states[self.valid], self.labels[self.valid]
        return s.reshape(-1, s.shape[-1]), a.reshape(-1)


@torch.no_grad()
def labelled_rollout(
    policy: Policy,
    plant: Plant,
    driver: HumanDriver,
    obs0: np.ndarray,
    n_steps: int,
    beta: float = 0.0,
    rng: np.random.Generator | None = None,
) -> Labelled:
    """Roll the mixture ``beta * human + (1 - beta) * policy`` out on ``plant`` and label it.

    The plant is stepped at the driver's internal step (``driver.h``, 0.02 s): the policy's
    action is held over each 0.1 s step (as in :func:`mpcil.sim.rollout.simulate`), the human, on
    the steps it drives (drawn per sample and step with probability ``beta``), steers its own
    wheel at every internal step (as in :meth:`mpcil.human.HumanDriver.drive`). Meanwhile a
    :class:`mpcil.human.shadow.ShadowDriver` perceives every internal step and gives the labels.

    Args:
        policy: the learner (``action``, ``nx``; called on (B, nx) states).
        plant: the black box.
        driver: a :class:`mpcil.human.HumanDriver` on ``plant``.
        obs0: start observations (B, 6), e.g. the ``obs0`` of CL windows.
        n_steps: policy steps of ``DT`` (the rollout length).
        beta: probability that the human drives a step.
        rng: draws the mixture (needed if ``0 < beta < 1``).

    Returns:
        The visited states and the human's labels there (:class:`Labelled`).

    Raises:
        ValueError: ``beta`` outside [0, 1], or ``n_steps`` not an integer >= 1.
    """
    from mpcil.human.shadow import ShadowDriver

    if not 0.0 <= beta <= 1.0:
        raise ValueError(f"beta={beta!r} must be a probability in [0, 1]")
    if int(n_steps) != n_steps or n_steps < 1:
        raise ValueError(f"n_steps={n_steps!r} must be a positive number of {DT} s steps")
    if abs(driver.record_dt - DT) > 1e-12:
        raise ValueError(f"the driver records every {driver.record_dt} s; DAgger needs {DT} s")
    obs0 = np.atleast_2d(np.asarray(obs0, dtype=float))
    b, n, every, h = obs0.shape[0], int(n_steps), driver.every, driver.h
    action, nx = policy.action, policy.nx
    dtype = next((p.dtype for p in policy.parameters()), torch.float64)
    if beta in (0.0, 1.0):
        expert = np.full((b, n), beta == 1.0)
    else:
        if rng is None:
            raise ValueError("a beta strictly between 0 and 1 needs an rng to draw the mixture")
        expert = rng.random((b, n)) < beta
    shadow = (
        driver.shadow(obs0, n * every + 1)
        if hasattr(driver, "shadow")  # a driver family with a shadow mode of its own
        else ShadowDriver(driver, obs0, n * every + 1)
    )
    state = plant.initial_state(obs0)
    obs = plant.observe(state)
    states = np.empty((b, n, nx))
    wheel_at = np.empty((b, n + 1))  # the driver's wheel at each sampling instant
    delta_at = np.empty((b, n))  # the commanded angle in force at t (the state's delta)
    for t in range(n):
        u = policy(torch.from_numpy(obs[:, :nx]).to(dtype))[:, 0].numpy().astype(float)
        human = expert[:, t]
        for j in range(every):
            wheel = shadow.perceive(obs)
            if j == 0:
                wheel_at[:, t] = wheel
                states[:, t, :5] = obs[:, :5]
                delta_at[:, t] = np.where(human, wheel, u if action == "delta" else obs[:, 5])
                if nx == 6:
                    states[:, t, 5] = delta_at[:, t]
            state = _step_mixed(plant, state, human, wheel, u, action, h)
            obs = plant.observe(state)
    wheel_at[:, n] = shadow.perceive(obs)
    if action == "delta":
        labels = wheel_at[:, :n].copy()
    else:
        labels = (wheel_at[:, 1:] - delta_at) / DT  # as Trajectory.delta_rate on the human's laps
    valid = np.all(np.isfinite(states), axis=(1, 2)) & np.all(np.isfinite(labels), axis=1)
    if hasattr(policy, "mpc_failures"):
        policy.mpc_failures()
    return Labelled(states, labels, expert, valid)


def _step_mixed(
    plant: Plant,
    state: np.ndarray,
    human: np.ndarray,
    wheel: np.ndarray,
    u: np.ndarray,
    action: str,
    h: float,
) -> np.ndarray:
    """One internal step: the human's wheel angle where ``human``, the policy's action elsewhere
    (non-finite actions of a diverged sample are replaced by 0; that sample is dropped later)."""
    u = np.where(np.isfinite(u), u, 0.0)
    wheel = np.where(np.isfinite(wheel), wheel, 0.0)
    if human.all():
        return plant.step(state, wheel, "delta", dt=h)
    if not human.any():
        return plant.step(state, u, action, dt=h)
    out = np.empty_like(state)
    out[human] = plant.step(state[human], wheel[human], "delta", dt=h)
    out[~human] = plant.step(state[~human], u[~human], action, dt=h)
    return out


class Aggregate:
    """The growing DAgger dataset: (state, action) pairs, the human's demonstrations first."""

    def __init__(self, states: np.ndarray, actions: np.ndarray) -> None:
        """Start the dataset from the human's demonstrated pairs.

        Args:
            states: demonstrated states (N, nx).
            actions: the human's actions there (N,).
        """
        self.states: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        self.n_demonstrated = 0
        self.add(states, actions)
        self.n_demonstrated = len(self)

    def add(self, states: np.ndarray, actions: np.ndarray) -> int:
        """Append (state, action) pairs.

        Args:
            states: states (N, nx), with the dataset's number of columns.
            actions: actions (N,).

        Returns:
            N, the number of pairs added.

        Raises:
            ValueError: shapes that do not pair up, or another number of state columns.
        """
        states = np.asarray(states, dtype=float)
        actions = np.asarray(actions, dtype=float).reshape(-1)
        if states.ndim != 2 or states.shape[0] != actions.size:
            raise ValueError(
                f"states (N, nx) and actions (N,) must pair up, got shapes {states.shape} "
                f"and {actions.shape}"
            )
        if self.states and states.shape[1] != self.states[0].shape[1]:
            raise ValueError(
                f"states have {states.shape[1]} columns, the dataset {self.states[0].shape[1]}"
            )
        self.states.append(states)
        self.actions.append(actions)
        return int(actions.size)

    def __len__(self) -> int:
        return int(sum(a.size for a in self.actions))

    @property
    def n_labelled(self) -> int:
        """Pairs labelled by the human on the learner's states (not the demonstrations)."""
        return len(self) - self.n_demonstrated

    def tensors(self) -> dict[str, torch.Tensor]:
        """The whole dataset as the training batches' tensors.

        Returns:
            ``{"states": (N, nx), "actions": (N, 1)}``, float64, demonstrations first.
        """
        return {
            "states": torch.as_tensor(np.concatenate(self.states), dtype=torch.float64),
            "actions": torch.as_tensor(np.concatenate(self.actions), dtype=torch.float64)[:, None],
        }


class _AggregateData:
    """What :func:`mpcil.algos.fit` needs of a data module: the aggregate to train on, the
    human's held-out OL windows to validate on."""

    def __init__(
        self, aggregate: Aggregate, datamodule: DemoDataModule, batch: int, seed: int
    ) -> None:
        from mpcil.algos.datamodule import _DictDataset

        self.action, self.horizon = datamodule.action, datamodule.horizon
        self._train = _DictDataset(aggregate.tensors())
        self._val = datamodule.loader("ol", "val")
        self.batch, self.seed = int(batch), int(seed)

    def loader(self, kind: str, split: str) -> DataLoader:
        if split == "val":
            return self._val
        gen = torch.Generator().manual_seed(self.seed)
        return DataLoader(self._train, batch_size=self.batch, shuffle=True, generator=gen)


class DAgger:
    """``algo=dagger``'s stage: interactive labelling by the synthetic human, aggregated.

    Args:
        beta0: probability that the human drives a step in iteration 1 (0: the learner alone).
        beta_decay: ``beta_i = beta0 * beta_decay ** (i - 1)``.
        driver: overrides of the calibrated driver parameters (the ``demos.driver`` node: the
            labeller is the driver that made the demonstrations); None values are ignored. A
            driver family's name (``demos.driver=two_point``) labels with that family, with the
            parameters its laps were driven with.
        iterations, epochs, steps, windows: the budget's ``dagger_*`` values unless given
            (iterations K; BC epochs on the aggregate per iteration; policy steps of a rollout;
            start windows per iteration, None: every CL training window).
    """

    name = "dagger"
    data = "ol"
    needs_plant = True
    interactive = True  # mpcil.algos.fit hands it the whole stage (:meth:`run`)

    def __init__(
        self,
        beta0: float = 0.0,
        beta_decay: float = 0.5,
        driver: Mapping[str, float] | str | None = None,
        iterations: int | None = None,
        epochs: int | None = None,
        steps: int | None = None,
        windows: int | None = None,
    ) -> None:
        if not 0.0 <= float(beta0) <= 1.0:
            raise ValueError(f"dagger beta0={beta0!r} must be a probability in [0, 1]")
        if not 0.0 <= float(beta_decay) <= 1.0:
            raise ValueError(f"dagger beta_decay={beta_decay!r} must be in [0, 1]")
        for key, value in (
            ("iterations", iterations),
            ("epochs", epochs),
            ("steps", steps),
            ("windows", windows),
        ):
            if value is not None and (isinstance(value, bool) or int(value) != value or value < 1):
                raise ValueError(f"dagger {key}={value!r} must be a positive integer (or null)")
        self.beta0, self.beta_decay = float(beta0), float(beta_decay)
        if isinstance(driver, str):
            from mpcil.human.families import family

            family(driver)  # an unknown name: one line naming the accepted ones
            driver = None
        self.driver_overrides = {
            k: float(v) for k, v in dict(driver or {}).items() if v is not None
        }
        self.sizes: dict[str, Any] = {
            "iterations": iterations,
            "epochs": epochs,
            "steps": steps,
            "windows": windows,
        }
        self.max_batches: int | None = None
        self.stopping: dict[str, Any] = {}  # the budget's stopping rule for each round's BC
        self.plant: Plant | None = None
        self._bc = AggregateBC()

    # ------------------------------------------------------------------ configuration
    def bind(self, plant: Plant) -> "DAgger":
        """Roll out on ``plant`` (the training loop binds the row's plant before the stage).

        Args:
            plant: the row's black box.

        Returns:
            This objective.

        Raises:
            ValueError: ``plant`` is not a :class:`mpcil.plants.Plant`.
        """
        if not isinstance(plant, Plant):
            raise ValueError(
                f"dagger needs a mpcil.plants.Plant to roll out on, got {type(plant).__name__}"
            )
        self.plant = plant
        return self

    def use_budget(self, budget: Budget) -> "DAgger":
        """Take the sizes not given explicitly from ``budget`` (``dagger_*``), the batch cap of OL
        stages (``max_ol_batches``) and the stopping rule (``stop_patience``, ``stop_min_change``:
        each round's BC epochs stop and restore as an OL stage's).

        Args:
            budget: the row's training budget.

        Returns:
            This objective.
        """
        for key in self.sizes:
            if self.sizes[key] is None:
                self.sizes[key] = getattr(budget, f"dagger_{key}")
        self.max_batches = budget.max_ol_batches
        patience = getattr(budget, "stop_patience", None)
        if patience is not None:
            self.stopping = {
                "patience": patience,
                "min_change": budget.stop_min_change,
                "restore_best": True,
            }
        return self

    def beta(self, iteration: int) -> float:
        """The mixture probability of iteration ``i``: ``beta_i = beta0 * beta_decay^(i - 1)``.

        Args:
            iteration: the iteration, from 1.

        Returns:
            The probability that the human drives a step of that iteration's rollouts.
        """
        return self.beta0 * self.beta_decay ** (iteration - 1)

    def loss(self, policy: Policy, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Behavioural-cloning loss on the aggregate's pairs (as BC, paper sec. 4.5).

        Args:
            policy: the policy being trained.
            batch: ``states`` (B, nx) and ``actions`` (B, 1) of the aggregate.

        Returns:
            The scalar mean squared action error.
        """
        return self._bc.loss(policy, batch)

    def labeller(self, plant: Plant, laps: list[Trajectory]) -> HumanDriver:
        """The synthetic human of the demonstrations, on ``plant``.

        Args:
            plant: the black box DAgger rolls out on.
            laps: the demonstrations (their ``meta`` says who drove them, on which plant).

        Returns:
            A :class:`mpcil.human.HumanDriver` with the calibrated parameters of ``plant`` and the
            objective's driver overrides.

        Raises:
            ValueError: demonstrations that are not synthetic, or driven on another plant.
        """
        from mpcil.human import HumanDriver, calibrated_params

        sources = {str(lap.meta.get("source", "")) for lap in laps}
        if sources != {"synthetic"}:
            raise ValueError(
                f"algo=dagger labels with the synthetic human, but the demonstrations come from "
                f"{sorted(sources)}: its labels would be another driver's; accepted: "
                "demos=synthetic"
            )
        plants = {str(lap.meta.get("plant", plant.name)) for lap in laps}
        if plants != {plant.name}:
            raise ValueError(
                f"the demonstrations were driven on plant {sorted(plants)}, DAgger rolls out on "
                f"{plant.name!r}; the labeller must drive the demonstrations' car"
            )
        families = {str(lap.meta.get("driver", "donges")) for lap in laps}
        if families != {"donges"}:
            from mpcil.human.families import family

            if len(families) > 1:
                raise ValueError(f"the demonstrations come from several drivers {sorted(families)}")
            fam = family(families.pop())
            if "driver_params" not in laps[0].meta:
                raise ValueError(
                    f"the {fam.name} laps do not carry their driver's parameters "
                    "(meta['driver_params']); accepted: laps of mpcil.demos.synthetic.generate"
                )
            return fam.driver(plant, fam.params.from_dict(laps[0].meta["driver_params"]))
        params = calibrated_params(plant.name).with_values(**self.driver_overrides)
        return HumanDriver(plant, params)

    # ------------------------------------------------------------------ the stage
    def run(
        self,
        policy: Policy,
        datamodule: DemoDataModule,
        logger: Logger | None = None,
        progress: bool = True,
        max_time: float | None = None,
        *,
        fit_stage: Callable[..., dict[str, Any]],
    ) -> tuple[dict[str, Any], dict[str, list[float]]]:
        """Run the DAgger iterations on ``policy`` (in place).

        Args:
            policy: the NN policy, trained in place.
            datamodule: the demonstrations' windows (the aggregate starts from them).
            logger: unused (the iterations log through the stage's history).
            progress: show progress bars.
            max_time: seconds left for the whole stage (None: no limit).
            fit_stage: trains ``policy`` for one stage,
                ``fit_stage(policy, name, epochs, max_batches, objective, datamodule, progress,
                max_time)``; the stage runner (:func:`mpcil.algos.stages.fit`) passes it, so that
                this module does not import the runner that imports it.

        Returns:
            The stage summary (with ``metrics``: ``dagger/labels``, ``dagger/iterations``,
            ``dagger/label_gap``) and the per-epoch history (``dagger/train_loss``,
            ``dagger/val_loss``; epochs counted over all iterations).
        """

        if self.plant is None:
            raise RuntimeError("DAgger has no plant: bind(plant) before training")
        if any(v is None for k, v in self.sizes.items() if k != "windows"):
            raise RuntimeError("DAgger has no sizes: use_budget(budget) before training")
        t0 = time.perf_counter()
        plant = self.plant
        driver = self.labeller(plant, datamodule.laps)
        train = datamodule.data["ol_train"]
        aggregate = Aggregate(
            train["states"].reshape(-1, datamodule.nx).numpy(), train["actions"].reshape(-1).numpy()
        )
        starts = datamodule.data["cl_train"]["obs0"].numpy()
        batch = datamodule.ol_batch * datamodule.ol_steps  # samples per Adam step, as BC
        rng = np.random.default_rng([datamodule.seed, RNG_STREAM])
        epochs, iterations = int(self.sizes["epochs"]), int(self.sizes["iterations"])
        history: dict[str, list[float]] = {}
        per_iteration: list[dict[str, float]] = []
        done, ran = 0, 0
        for i in range(1, iterations + 1):
            if max_time is not None and time.perf_counter() - t0 >= max_time:
                break
            windows = self.sizes["windows"]
            pick = (
                np.sort(rng.choice(len(starts), size=windows, replace=False))
                if windows is not None and windows < len(starts)
                else np.arange(len(starts))
            )
            beta = self.beta(i)
            rollout = labelled_rollout(
                policy, plant, driver, starts[pick], int(self.sizes["steps"]), beta, rng
            )
            states, labels = rollout.pairs()
            gap = _label_gap(policy, states, labels)
            d = np.abs(states[:, 3])
            added = aggregate.add(states, labels)
            remaining = None if max_time is None else max_time - (time.perf_counter() - t0)
            out = fit_stage(
                policy,
                "dagger",
                epochs,
                self.max_batches,
                AggregateBC(),
                _AggregateData(aggregate, datamodule, batch, datamodule.seed + i),
                progress,
                remaining,
                **self.stopping,
            )
            row = {
                "dagger/labels": float(aggregate.n_labelled),
                "dagger/labels_added": float(added),
                "dagger/beta": beta,
                "dagger/label_gap": gap,
                "dagger/off_road_fraction": float(np.mean(d > plant.track.lane_width / 2)),
                "dagger/dataset": float(len(aggregate)),
            }
            ran += int(out["stages"][0]["epochs"])
            if self.stopping:  # the round's BC epochs, which the stopping rule may cut short
                row["dagger/epochs"] = float(out["stages"][0]["epochs"])
            for key, values in out["history"].items():
                if values:
                    row[key.replace("dagger/", "dagger/iter_")] = values[-1]
                for value in values:
                    history.setdefault(key, []).append(value)
            per_iteration.append(row)
            if logger is not None:
                logger.log_metrics(row, step=i)
                for key in out["history"]:
                    n_epochs = len(out["history"][key])
                    first = len(history[key]) - n_epochs
                    for e, value in enumerate(out["history"][key]):
                        logger.log_metrics({key: value, "epoch": first + e})
            done = i
        summary = {
            "name": self.name,
            "epochs": ran,
            "iterations": done,
            "time_s": time.perf_counter() - t0,
            "skipped": False,
            "labels": aggregate.n_labelled,
            "demonstrated": aggregate.n_demonstrated,
            "per_iteration": per_iteration,
            "metrics": {
                "dagger/labels": float(aggregate.n_labelled),
                "dagger/iterations": float(done),
                "dagger/label_gap": per_iteration[-1]["dagger/label_gap"] if done else float("nan"),
                **({"train/dagger/epochs": float(ran)} if self.stopping else {}),
            },
        }
        for key, values in history.items():
            if values:
                summary[key.split("/", 1)[1]] = values[-1]
        return summary, history


@torch.no_grad()
def _label_gap(policy: Policy, states: np.ndarray, labels: np.ndarray) -> float:
    """Mean |pi(s) - a_human(s)| on the newly labelled states (before retraining on them): the
    learner's error on its own state distribution, which DAgger drives down."""
    if states.shape[0] == 0:
        return float("nan")
    dtype = next((p.dtype for p in policy.parameters()), torch.float64)
    pred = policy(torch.as_tensor(states, dtype=dtype))[:, 0].double().numpy()
    if hasattr(policy, "mpc_failures"):
        policy.mpc_failures()
    return float(np.mean(np.abs(pred - labels)))
