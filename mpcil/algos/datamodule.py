"""Demonstrations cut into training windows (paper sec. 4.1) as a LightningDataModule.

Each lap is cut into windows of ``T`` seconds with an overlap of ``T/2``:

- **open-loop (OL)** windows, ``T = 2`` s: 20 consecutive samples, each a training pair
  ``(s*_t, a*_t)`` plus the human pose ``(d*, phi*)`` at ``t + N`` (the SL target, N the MPC
  horizon; steps whose ``t + N`` lies past the lap's end are masked out). A loss is averaged over
  all the steps of the windows of a batch. Batches of 64 windows.
- **closed-loop (CL)** windows, ``T = 10`` s: 101 samples ``s*_0 .. s*_100`` (100 policy steps),
  with the full plant observation at the start (including the steering angle, which the plant
  needs even when the policy's action is ``delta``). Batches of 10 windows.

Validation: one batch of OL windows (64) and one batch of CL windows (10) are drawn at random
(seeded) and held out; training windows that share a sample with a held-out window of the same
kind are dropped, so no training sample is also a validation sample. The action ``a*`` is
``Trajectory.actions(action)``: the steering angle, or its finite-difference rate.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from mpcil.core.model import check_action, state_names
from mpcil.core.vehicle import DT
from mpcil.plants.base import OBS_NAMES

if TYPE_CHECKING:
    from mpcil.core.trajectory import Trajectory
    from mpcil.demos.base import Demonstrations

OL_SECONDS = 2.0
CL_SECONDS = 10.0
KINDS = ("ol", "cl")


@dataclass(frozen=True)
class WindowIndex:
    """Where windows lie: lap number and first sample of each, and the window length."""

    lap: np.ndarray
    start: np.ndarray
    length: int

    def __len__(self) -> int:
        return int(self.lap.size)

    def overlaps(self, other: "WindowIndex") -> np.ndarray:
        """Which windows share a sample with any window of ``other`` (same lap, intersecting spans).

        Args:
            other: windows of the same laps.

        Returns:
            A boolean mask (len(self),).
        """
        out = np.zeros(len(self), dtype=bool)
        for lap, start in zip(other.lap, other.start):
            same = self.lap == lap
            out |= same & (self.start < start + other.length) & (start < self.start + self.length)
        return out

    def subset(self, mask_or_idx: np.ndarray) -> "WindowIndex":
        """The windows selected by a boolean mask or an index array.

        Args:
            mask_or_idx: a mask (len(self),) or integer indices.

        Returns:
            A new :class:`WindowIndex` of the same window length.
        """
        return WindowIndex(self.lap[mask_or_idx], self.start[mask_or_idx], self.length)


def window_index(lap_lengths: list[int], length: int, stride: int) -> WindowIndex:
    """All windows of ``length`` samples every ``stride`` samples that fit inside each lap
    (paper sec. 4.1: OL and CL windows of the demonstrations).

    Args:
        lap_lengths: samples per lap.
        length: samples per window.
        stride: samples between the starts of consecutive windows.

    Returns:
        The windows' laps and starts.

    Raises:
        ValueError: ``length`` or ``stride`` below 1.
    """
    if length < 1 or stride < 1:
        raise ValueError(f"window length and stride must be >= 1, got {length}, {stride}")
    laps, starts = [], []
    for i, n in enumerate(lap_lengths):
        s = np.arange(0, n - length + 1, stride)
        laps.append(np.full(s.size, i))
        starts.append(s)
    return WindowIndex(np.concatenate(laps).astype(int), np.concatenate(starts).astype(int), length)


class _DictDataset(Dataset):
    def __init__(self, tensors: dict[str, torch.Tensor]) -> None:
        self.tensors = tensors
        self.n = next(iter(tensors.values())).shape[0]

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {k: v[i] for k, v in self.tensors.items()}


def split_windows(
    index: WindowIndex, n_val: int, rng: np.random.Generator
) -> tuple[WindowIndex, WindowIndex]:
    """Hold out ``n_val`` random windows; drop the training windows that overlap them (so no
    validation sample is trained on).

    Args:
        index: all windows of one kind.
        n_val: windows to hold out.
        rng: draws the held-out windows.

    Returns:
        ``(train, val)`` windows.

    Raises:
        ValueError: ``n_val`` not in ``[1, len(index))``, or no training window left.
    """
    if n_val < 1 or n_val >= len(index):
        raise ValueError(
            f"cannot hold out {n_val} of {len(index)} windows; need 1 <= n_val < "
            f"{len(index)} (more demonstration data or a smaller validation batch)"
        )
    val_idx = np.sort(rng.choice(len(index), size=n_val, replace=False))
    val = index.subset(val_idx)
    train = index.subset(~index.overlaps(val))
    if len(train) == 0:
        raise ValueError("no training windows left after holding out the validation windows")
    return train, val


class DemoDataModule(L.LightningDataModule):
    """OL and CL windows of the demonstrations for one ``action`` (paper sec. 4.1).

    Args:
        demos: a ``mpcil.demos.Demonstrations`` (its ``laps`` are ``Trajectory`` objects at
            ``dt = 0.1`` s).
        action: ``"delta"`` or ``"delta_rate"``: selects the state columns and the target ``a*``.
        horizon: MPC horizon N (steps) of the SL target ``(d*, phi*)`` at ``t + N``; 0 when no
            SL stage is run.
        ol_batch, cl_batch: windows per batch (paper: 64 and 10).
        ol_batches: when set, the OL windows are cut into this many batches instead (one of
            them held out when ``val_windows`` is None), and ``ol_batch`` becomes
            ``round(windows / ol_batches)``: the ``samples`` reading of
            :attr:`mpcil.algos.Budget.ol_batching`.
        val_windows, cl_val_windows: windows held out (default: one batch of each kind, at most
            half the windows when the demonstrations are tiny).
        val_share: when set, the share in (0, 1) of the OL and of the CL windows held out
            (rounded, at least one), instead of ``val_windows`` / ``cl_val_windows``.
        seed: seeds the validation draw and the shuffling.
        kind: which windows ``train_dataloader`` / ``val_dataloader`` serve: ``"ol"`` or ``"cl"``
            (:func:`mpcil.algos.fit` sets it per stage).
    """

    def __init__(
        self,
        demos: Demonstrations | Sequence[Trajectory],
        action: str = "delta",
        horizon: int = 0,
        ol_batch: int = 64,
        cl_batch: int = 10,
        ol_batches: int | None = None,
        val_windows: int | None = None,
        cl_val_windows: int | None = None,
        seed: int = 0,
        kind: str = "ol",
        val_share: float | None = None,
        ol_seconds: float = OL_SECONDS,
        cl_seconds: float = CL_SECONDS,
        overlap: float = 0.5,
    ) -> None:
        super().__init__()
        self.action = check_action(action)
        self.state_names = state_names(action)
        self.nx = len(self.state_names)
        if int(horizon) != horizon or horizon < 0:
            raise ValueError(
                f"horizon must be a non-negative integer number of steps, got {horizon!r}"
            )
        if ol_batches is not None and (int(ol_batches) != ol_batches or ol_batches < 2):
            raise ValueError(f"ol_batches must be an integer >= 2 (or None), got {ol_batches!r}")
        if ol_batch < 1 or cl_batch < 1:
            raise ValueError(
                f"batch sizes must be >= 1, got ol_batch={ol_batch}, cl_batch={cl_batch}"
            )
        self.horizon = int(horizon)
        self.ol_batch, self.cl_batch = int(ol_batch), int(cl_batch)
        self.seed = int(seed)
        self.kind = kind
        laps = list(demos) if isinstance(demos, Sequence) else list(demos.laps)
        if not laps:
            raise ValueError("demonstrations contain no laps")
        for i, lap in enumerate(laps):
            if abs(lap.dt - DT) > 1e-9:
                raise ValueError(f"lap {i} is sampled every {lap.dt} s; accepted: dt = {DT} s")
        self.laps = laps
        self.track = getattr(demos, "track", None)
        self.digest = getattr(demos, "digest", None)
        if not 0.0 <= overlap < 1.0:
            raise ValueError(
                f"window overlap={overlap!r} must be a fraction in [0, 1) "
                "(paper sec. 4.1: 0.5, i.e. T/2)"
            )
        self.ol_steps = int(round(ol_seconds / DT))
        self.cl_steps = int(round(cl_seconds / DT))  # policy steps; cl windows have +1 samples
        if self.ol_steps < 1 or self.cl_steps < 1:
            raise ValueError(
                f"window lengths must be at least one step of {DT} s, got "
                f"ol_seconds={ol_seconds!r}, cl_seconds={cl_seconds!r}"
            )
        self.overlap = float(overlap)
        lengths = [len(lap) for lap in laps]
        rng = np.random.default_rng(self.seed)
        ol_all = window_index(lengths, self.ol_steps, self._stride(self.ol_steps))
        cl_all = window_index(lengths, self.cl_steps + 1, self._stride(self.cl_steps))
        if len(ol_all) < 2 or len(cl_all) < 2:
            raise ValueError(
                f"demonstrations too short: {len(ol_all)} OL and {len(cl_all)} CL "
                f"windows from laps of {lengths} samples; need at least 2 of each"
            )
        if ol_batches is not None:
            self.ol_batch = max(1, int(round(len(ol_all) / int(ol_batches))))
        if val_share is not None:
            if not 0.0 < float(val_share) < 1.0:
                raise ValueError(f"val_share={val_share!r} must be a share in (0, 1)")
            if val_windows is not None or cl_val_windows is not None:
                raise ValueError("val_share and val_windows / cl_val_windows are exclusive")
            val_windows = max(1, int(round(val_share * len(ol_all))))
            cl_val_windows = max(1, int(round(val_share * len(cl_all))))
        self.index = {}
        self.index["ol_train"], self.index["ol_val"] = split_windows(
            ol_all, val_windows or min(self.ol_batch, len(ol_all) // 2), rng
        )
        self.index["cl_train"], self.index["cl_val"] = split_windows(
            cl_all, cl_val_windows or min(self.cl_batch, len(cl_all) // 2), rng
        )
        self.ol_all, self.cl_all = ol_all, cl_all
        self.data = {k: self._tensors(k, idx) for k, idx in self.index.items()}

    # ------------------------------------------------------------------ building
    def _stride(self, steps: int) -> int:
        """Steps between window starts: ``T (1 - overlap)`` (T/2 for the paper's overlap)."""
        return max(1, int(round(steps * (1.0 - self.overlap))))

    def _tensors(self, name: str, idx: WindowIndex) -> dict[str, torch.Tensor]:
        states = [lap.states(self.action) for lap in self.laps]
        rows = np.arange(idx.length)
        if name.startswith("ol"):
            actions = [lap.actions(self.action) for lap in self.laps]
            s = np.stack([states[li][a + rows] for li, a in zip(idx.lap, idx.start)])
            u = np.stack([actions[li][a + rows] for li, a in zip(idx.lap, idx.start)])
            pose, valid = [], []
            for li, a in zip(idx.lap, idx.start):
                lap = self.laps[li]
                tgt = a + rows + self.horizon
                ok = tgt < len(lap)
                tgt = np.minimum(tgt, len(lap) - 1)
                pose.append(np.stack([lap.d[tgt], lap.phi[tgt]], axis=1))
                valid.append(ok)
            return {
                "states": torch.as_tensor(s, dtype=torch.float64),
                "actions": torch.as_tensor(u, dtype=torch.float64).unsqueeze(-1),
                "pose": torch.as_tensor(np.stack(pose), dtype=torch.float64),
                "pose_valid": torch.as_tensor(np.stack(valid)),
            }
        obs = [np.stack([getattr(lap, n) for n in OBS_NAMES], axis=1) for lap in self.laps]
        s = np.stack([states[li][a + rows] for li, a in zip(idx.lap, idx.start)])
        o0 = np.stack([obs[li][a] for li, a in zip(idx.lap, idx.start)])
        return {
            "states": torch.as_tensor(s, dtype=torch.float64),
            "obs0": torch.as_tensor(o0, dtype=torch.float64),
        }

    # ------------------------------------------------------------------ loaders
    def _check_kind(self, kind: str | None) -> str:
        kind = kind or self.kind
        if kind not in KINDS:
            raise ValueError(f"unknown window kind {kind!r}; accepted: {', '.join(KINDS)}")
        return kind

    def loader(self, kind: str, split: str) -> DataLoader:
        """A DataLoader over the ``kind`` windows of ``split``: shuffled batches (seeded) for
        training, the whole held-out set as one batch for validation.

        Args:
            kind: ``"ol"`` or ``"cl"``.
            split: ``"train"`` or ``"val"``.

        Returns:
            The loader of dicts of tensors (``states``, ``actions``, ...).

        Raises:
            ValueError: an unknown kind or split.
        """
        kind = self._check_kind(kind)
        if split not in ("train", "val"):
            raise ValueError(f"unknown split {split!r}; accepted: train, val")
        data = _DictDataset(self.data[f"{kind}_{split}"])
        batch = self.ol_batch if kind == "ol" else self.cl_batch
        if split == "val":
            return DataLoader(data, batch_size=len(data), shuffle=False)
        gen = torch.Generator().manual_seed(self.seed)
        return DataLoader(data, batch_size=batch, shuffle=True, generator=gen)

    def train_dataloader(self) -> DataLoader:
        """Lightning's training loader: the windows of the current stage's kind (:attr:`kind`).

        Returns:
            :meth:`loader` ``(kind, "train")``.
        """
        return self.loader(self.kind, "train")

    def val_dataloader(self) -> DataLoader:
        """Lightning's validation loader: the held-out windows of the current stage's kind.

        Returns:
            :meth:`loader` ``(kind, "val")``.
        """
        return self.loader(self.kind, "val")

    def validation_batch(self, kind: str = "ol") -> dict[str, torch.Tensor]:
        """The whole held-out batch of ``kind`` windows.

        Args:
            kind: ``"ol"`` or ``"cl"``.

        Returns:
            Its tensors by name (``states`` (B, T, nx), ``actions`` (B, T, 1), ...).

        Raises:
            ValueError: an unknown kind.
        """
        return self.data[f"{self._check_kind(kind)}_val"]

    # ------------------------------------------------------------------ summary
    def describe(self) -> dict[str, Any]:
        """Window counts (logged with a run).

        Returns:
            The action, horizon, laps, window lengths (steps) and the OL and CL windows in all,
            for training and held out.
        """
        return {
            "action": self.action,
            "horizon": self.horizon,
            "laps": len(self.laps),
            "ol_steps": self.ol_steps,
            "cl_steps": self.cl_steps,
            "ol_windows": len(self.ol_all),
            "ol_batch": self.ol_batch,
            "ol_train": len(self.index["ol_train"]),
            "ol_val": len(self.index["ol_val"]),
            "cl_windows": len(self.cl_all),
            "cl_train": len(self.index["cl_train"]),
            "cl_val": len(self.index["cl_val"]),
        }
