"""Small pieces a row's steps share: a factory called with the keywords it accepts, and the
laps as the table a run logs (``rollout.csv``)."""

from __future__ import annotations

import inspect
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import pandas as pd

    from mpcil.core.trajectory import Trajectory

__all__ = ["call_with", "rollout_frame"]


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
