"""The budget's readings of what the paper leaves open (sec. 4.1): OL batching and SL epochs."""

import math

import pytest
from _fixtures import make_demos

from mpcil.algos import Budget, make_datamodule, make_stages
from mpcil.config.build import ConfigError, validate
from mpcil.config.factories import make_policy


@pytest.fixture(scope="module")
def demos():
    return make_demos(n_laps=3, seed=0)


def test_samples_reading_cuts_the_paper_number_of_batches() -> None:
    budget = Budget(ol_batching="samples")
    assert budget.ol_batches() == math.ceil(2257 / 64) == 36
    assert Budget(ol_batching="windows").ol_batches() is None
    assert Budget(ol_batching="samples", ol_samples=640, ol_batch=64).ol_batches() == 10


def test_samples_reading_holds_out_one_batch_and_serves_the_rest(demos) -> None:
    pol = make_policy("nn", demos.track)
    windows = make_datamodule(demos, pol, Budget(ol_batch=8, ol_batching="windows"))
    samples = make_datamodule(demos, pol, Budget(ol_batch=8, ol_batching="samples", ol_samples=80))
    n = windows.describe()["ol_windows"]
    assert samples.describe()["ol_windows"] == n
    assert samples.ol_batch == round(n / 10)
    assert samples.describe()["ol_val"] == samples.ol_batch
    train = samples.describe()["ol_train"]
    assert len(samples.loader("ol", "train")) == math.ceil(train / samples.ol_batch)
    assert windows.ol_batch == 8 and windows.describe()["ol_val"] == 8


def test_sl_epochs_sets_only_the_sl_stage() -> None:
    stages = make_stages("sl_bc", Budget(ol_epochs=25, sl_epochs=60))
    assert [(s.name, s.epochs) for s in stages] == [("sl", 60), ("bc", 25)]
    stages = make_stages("sl_sc", Budget(ol_epochs=7, sc_epochs=3))
    assert [(s.name, s.epochs) for s in stages] == [("sl", 7), ("sc", 3)]


def test_unknown_batching_reading_is_rejected_with_the_accepted_ones() -> None:
    with pytest.raises(ValueError, match=r"ol_batching='batches'.*accepted: windows, samples"):
        Budget(ol_batching="batches")
    with pytest.raises(ValueError, match="sl_epochs must be a positive integer"):
        Budget(sl_epochs=0)


def test_batching_reading_is_a_config_value() -> None:
    from hydra import compose, initialize_config_module

    with initialize_config_module("mpcil.conf", version_base="1.3"):
        cfg = compose("config", overrides=["budget.ol_batching=samples", "budget.sl_epochs=40"])
        validate(cfg)
        assert (cfg.budget.ol_batching, cfg.budget.sl_epochs) == ("samples", 40)
        bad = compose("config", overrides=["budget.ol_batching=minibatch"])
    with pytest.raises(ConfigError, match="ol_batching='minibatch'"):
        validate(bad)
