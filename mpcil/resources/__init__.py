"""Package data: the paper's Table 1 (Acerbo et al., IFAC 2023) and calibrated parameters."""

from __future__ import annotations

from importlib import resources
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["PAPER_ROWS", "paper_table1", "resource_path"]

PAPER_ROWS = ("1", "2", "3", "4", "5", "6", "7", "8", "human")
"""Row keys of ``paper_table1.csv`` in the paper's order."""


def resource_path(name: str):
    """A :class:`importlib.resources` traversable for the packaged file ``name``.

    Args:
        name: the file's name in ``mpcil/resources``.

    Returns:
        The traversable (``open``, ``read_text``).
    """
    return resources.files(__name__).joinpath(name)


def paper_table1() -> pd.DataFrame:
    """The paper's Table 1, indexed by row key (``"1"``..``"8"``, ``"human"``).

    Returns:
        A DataFrame with the columns policy, algorithm, action, d_la_m and the metrics
        ol_error_mean, ol_error_std, cl_likelihood, off_road_steps, jerk_mean, jerk_std, d_mean,
        d_std, srr_per_min. Empty cells (the paper's "/" and blanks) are NaN.
    """
    import pandas as pd

    with resource_path("paper_table1.csv").open("r") as fh:
        table = pd.read_csv(fh, dtype={"row": str})
    return table.set_index("row")
