"""OL/CL windows (paper sec. 4.1): counts, shapes, targets and no train/val overlap."""

import numpy as np
import pytest
import torch
from _fixtures import make_demos

from mpcil.algos.datamodule import DemoDataModule, WindowIndex, window_index


@pytest.fixture(scope="module")
def demos():
    return make_demos(n_laps=3, seed=1)


def samples(idx: WindowIndex) -> set[tuple[int, int]]:
    return {(int(li), int(a) + k) for li, a in zip(idx.lap, idx.start) for k in range(idx.length)}


def test_window_index_counts():
    idx = window_index([230, 230, 100], length=20, stride=10)
    assert len(idx) == 22 + 22 + 9
    assert idx.start[:3].tolist() == [0, 10, 20] and idx.start[21] == 210
    cl = window_index([230], length=101, stride=50)
    assert cl.start.tolist() == [0, 50, 100]


def test_counts_and_shapes(demos):
    assert [len(lap) for lap in demos.laps] == [230, 230, 230]
    dm = DemoDataModule(demos, "delta", horizon=7, ol_batch=8, cl_batch=2, seed=0)
    info = dm.describe()
    assert (info["ol_windows"], info["ol_val"], info["cl_windows"], info["cl_val"]) == (66, 8, 9, 2)
    assert info["ol_steps"] == 20 and info["cl_steps"] == 100
    # dropped training windows = those sharing a sample with a validation window
    n_drop = int(dm.ol_all.overlaps(dm.index["ol_val"]).sum())
    assert info["ol_train"] == 66 - n_drop and 8 <= n_drop <= 8 * 3
    tr = dm.data["ol_train"]
    assert tr["states"].shape == (info["ol_train"], 20, 5)
    assert tr["actions"].shape == (info["ol_train"], 20, 1)
    assert tr["pose"].shape == (info["ol_train"], 20, 2) and tr["states"].dtype == torch.float64
    cl = dm.data["cl_train"]
    assert cl["states"].shape == (info["cl_train"], 101, 5) and cl["obs0"].shape[1] == 6
    batch = next(iter(dm.loader("ol", "train")))
    assert batch["states"].shape == (8, 20, 5)
    assert next(iter(dm.loader("ol", "val")))["states"].shape == (8, 20, 5)
    assert next(iter(dm.loader("cl", "train")))["states"].shape[0] == 2


@pytest.mark.parametrize("kind", ["ol", "cl"])
def test_no_train_val_overlap(demos, kind):
    for seed in range(3):
        dm = DemoDataModule(demos, "delta", ol_batch=8, cl_batch=2, seed=seed)
        assert not samples(dm.index[f"{kind}_train"]) & samples(dm.index[f"{kind}_val"])


def test_seeded_split(demos):
    a = DemoDataModule(demos, "delta", ol_batch=8, cl_batch=2, seed=3)
    b = DemoDataModule(demos, "delta", ol_batch=8, cl_batch=2, seed=3)
    c = DemoDataModule(demos, "delta", ol_batch=8, cl_batch=2, seed=4)
    assert np.array_equal(a.index["ol_val"].start, b.index["ol_val"].start)
    assert not (
        np.array_equal(a.index["ol_val"].start, c.index["ol_val"].start)
        and np.array_equal(a.index["ol_val"].lap, c.index["ol_val"].lap)
    )


def test_values_match_laps(demos):
    n = 7
    dm = DemoDataModule(demos, "delta", horizon=n, ol_batch=8, cl_batch=2, seed=0)
    idx, data = dm.index["ol_train"], dm.data["ol_train"]
    for i in range(len(idx)):
        lap, a = demos.laps[idx.lap[i]], idx.start[i]
        np.testing.assert_array_equal(data["states"][i].numpy(), lap.states("delta")[a : a + 20])
        np.testing.assert_array_equal(data["actions"][i, :, 0].numpy(), lap.delta[a : a + 20])
        t = np.arange(a, a + 20) + n
        ok = t < len(lap)
        assert data["pose_valid"][i].numpy().tolist() == ok.tolist()
        np.testing.assert_array_equal(data["pose"][i, ok, 0].numpy(), lap.d[t[ok]])
        np.testing.assert_array_equal(data["pose"][i, ok, 1].numpy(), lap.phi[t[ok]])
    # the last window of a lap (start 210) has its targets past the end for t >= 230 - 7
    last = np.flatnonzero(idx.start == 210)
    if last.size:
        assert data["pose_valid"][last[0]].sum().item() == 230 - 7 - 210
    cl_idx, cl = dm.index["cl_train"], dm.data["cl_train"]
    lap, a = demos.laps[cl_idx.lap[0]], cl_idx.start[0]
    np.testing.assert_array_equal(cl["states"][0, :, 3].numpy(), lap.d[a : a + 101])
    np.testing.assert_array_equal(
        cl["obs0"][0].numpy(),
        [lap.beta[a], lap.yaw_rate[a], lap.sigma[a], lap.d[a], lap.phi[a], lap.delta[a]],
    )


def test_delta_rate_targets(demos):
    dm = DemoDataModule(demos, "delta_rate", ol_batch=8, cl_batch=2, seed=0)
    idx, data = dm.index["ol_train"], dm.data["ol_train"]
    lap, a = demos.laps[idx.lap[0]], idx.start[0]
    assert data["states"].shape[-1] == 6
    rate = (lap.delta[a + 1 : a + 21] - lap.delta[a : a + 20]) / 0.1
    np.testing.assert_allclose(data["actions"][0, :, 0].numpy(), rate, rtol=1e-12, atol=1e-15)


def test_bad_input(demos):
    with pytest.raises(ValueError, match="cannot hold out 500"):
        DemoDataModule(demos, "delta", val_windows=500)
    with pytest.raises(ValueError, match="unknown action"):
        DemoDataModule(demos, "steer")
    with pytest.raises(ValueError, match="horizon"):
        DemoDataModule(demos, "delta", horizon=-1)
    short = type(demos)([demos.laps[0].slice(0, 50)], demos.track, "x")
    with pytest.raises(ValueError, match="too short"):
        DemoDataModule(short, "delta")
    dm = DemoDataModule(demos, "delta", ol_batch=8, cl_batch=2)
    with pytest.raises(ValueError, match="accepted: ol, cl"):
        dm.loader("xx", "train")
