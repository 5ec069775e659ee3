"""Small pieces a row's steps share: a factory called with the keywords it accepts, the laps as
the table a run logs (``rollout.csv``), and the noise ceiling of a driver on a road."""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import pandas as pd

    from mpcil.core.track import Track
    from mpcil.core.trajectory import Trajectory
    from mpcil.demos.base import Demonstrations
    from mpcil.experiment.pipeline import DemoSource
    from mpcil.plants.base import Plant

__all__ = ["call_with", "noise_ceiling_on", "rollout_frame"]


def call_with(factory: Callable[..., Any], **available: Any) -> Any:
    """Call ``factory`` with the arguments of ``available`` its signature names (``**kwargs``
    does not count: those go to e.g. the MPC layer), the partial's own keywords aside.

    Args:
        factory: a class, function or ``functools.partial``.
        **available: the arguments it may take (``track=``, ``demos=``).

    Returns:
        What ``factory`` returned.
    """
    import functools

    fn = factory.func if isinstance(factory, functools.partial) else factory
    params = inspect.signature(fn.__init__ if inspect.isclass(fn) else fn).parameters
    named = {k for k, p in params.items() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
    bound = getattr(factory, "keywords", {}) or {}
    kwargs = {k: v for k, v in available.items() if k in named and k not in bound}
    return factory(**kwargs)


def rollout_frame(rollouts: Sequence[Trajectory]) -> pd.DataFrame:
    """The laps as the table a run logs (``rollout.csv``).

    Args:
        rollouts: the laps (:class:`mpcil.core.trajectory.Trajectory`).

    Returns:
        A DataFrame: column ``lap`` (0, 1, ...), the signals, ``lane_width`` (m) and
        ``steering_ratio``, one row per sample.
    """
    import pandas as pd

    frames = []
    for i, traj in enumerate(rollouts):
        cols = traj.to_dict()
        frame = pd.DataFrame(cols)
        frame.insert(0, "lap", i)
        frame["lane_width"] = traj.lane_width
        frame["steering_ratio"] = traj.steering_ratio
        frames.append(frame)
    return pd.concat(frames, ignore_index=True)


def noise_ceiling_on(
    source: DemoSource,
    demos: Demonstrations,
    track: Track,
    plant: Plant,
    ceiling: Mapping[str, int],
) -> dict[str, float]:
    """The noise ceiling of the driver of ``demos`` on ``track``
    (:func:`mpcil.metrics.ceiling.noise_ceiling`): the other laps are driven on ``plant``.

    Args:
        source: where the demonstrations came from; it must have ``with_seed`` and ``seed``
            (:class:`mpcil.demos.sources.SyntheticDemos`), else there is no ceiling.
        demos: the demonstrations on ``track`` (the laps judge the others).
        track: the road; plant: the plant built on it.
        ceiling: ``{"laps": n, "drivers": k}`` (``budget.ceiling_laps``, ``ceiling_drivers``).

    Returns:
        The ``ceiling/`` metrics, or ``{}`` for demonstrations that cannot drive other laps.
    """
    from mpcil.metrics.ceiling import noise_ceiling

    if not (hasattr(source, "with_seed") and hasattr(source, "seed")):
        return {}

    def drive(seed: int, n_laps: int) -> Demonstrations:
        return source.with_seed(seed, n_laps).load(track, plant, progress=False)

    return noise_ceiling(
        demos, drive, int(source.seed), int(ceiling["laps"]), int(ceiling["drivers"])
    )
