"""Config composition (Hydra compose API) for every preset, and impossible values rejected
before any run exists: by the constructors' signatures (mpcil.config.check), the cross-group
checks (mpcil.config.build.validate) and the command-line pre-flight (mpcil.config.preflight)."""

from __future__ import annotations

from pathlib import Path

import pytest
from _fixtures import TABLE1_ROWS
from _params import duplicates, targets
from hydra import compose, initialize_config_dir

from mpcil.config.build import PARAM_ALIASES, build_row, row_params, validate
from mpcil.config.check import ConfigError
from mpcil.config.preflight import check_command_line
from mpcil.table import PRESET_ROWS

CONF = Path(__file__).resolve().parent.parent / "conf"

ROWS = TABLE1_ROWS  # preset -> (policy, algo, action, d_la): the paper's Table 1 rows


def _compose(*overrides: str, hydra: bool = True):
    with initialize_config_dir(str(CONF), version_base="1.3"):
        return compose("config", overrides=list(overrides), return_hydra_config=hydra)


def test_defaults_compose_to_a_valid_row() -> None:
    cfg = _compose()
    assert cfg.policy._target_ == "mpcil.policies.NNMPCPolicy"
    assert list(cfg.algo.stages) == ["sl"] and cfg.action.name == "delta_rate"
    assert cfg.lookahead.d_la == 30.0 and cfg.plant._target_ == "mpcil.plants.PacejkaPlant"
    assert cfg.demos.n_laps == 10 and cfg.budget.ol_epochs == 25 and cfg.policy.backend == "qp"
    assert cfg.tracking.experiment == "mpcil"
    validate(cfg)
    params = row_params(cfg)
    assert params["row"] == "nnmpc_sl_delta_rate_d30" and params["seed"] == 0


def test_package_conf_is_the_repository_conf() -> None:
    import mpcil.run

    pkg_conf = Path(mpcil.run.__file__).parent / mpcil.run.CONFIG_PATH
    assert pkg_conf.resolve() == CONF.resolve()
    assert (pkg_conf / "config.yaml").is_file()


@pytest.mark.parametrize("preset", sorted(ROWS))
def test_row_presets(preset: str) -> None:
    cfg = _compose(f"experiment={preset}")
    policy, algo, action, d_la = ROWS[preset]
    params = row_params(cfg)
    assert (params["policy"], params["algo"], params["action"]) == (policy, algo, action)
    assert cfg.lookahead.d_la == pytest.approx(d_la) and params["d_la"] == pytest.approx(d_la)
    assert list(cfg.algo.stages) == algo.split("_")
    assert cfg.row == preset == params["row"]
    validate(cfg)


def test_human_preset_is_a_policy_that_trains_nothing() -> None:
    cfg = _compose("experiment=human")
    assert cfg.policy._target_ == "mpcil.policies.HumanPolicy" and dict(cfg.algo.stages) == {}
    validate(cfg)
    assert row_params(cfg)["policy"] == "human"


def test_table1_sweeps_every_row_with_joblib() -> None:
    cfg = _compose("experiment=table1")
    params = cfg.hydra.sweeper.params
    assert list(params) == ["+experiment@_global_"]
    rows = params["+experiment@_global_"].split(",")
    assert sorted(rows) == sorted(PRESET_ROWS) == sorted([*ROWS, "human"])  # 8 rows + human
    assert rows[:2] == ["row8_nnmpc_sl_sc_rate_d9_72", "row7_nn_bc_sc"]  # longest jobs first
    assert cfg.hydra.launcher._target_.endswith("JoblibLauncher")
    assert cfg.hydra.launcher.n_jobs == 2
    # a launcher on the command line replaces table1's (e.g. a cluster launcher)
    basic = _compose("experiment=table1", "hydra/launcher=basic")
    assert basic.hydra.launcher._target_.endswith("BasicLauncher")
    assert _compose("experiment=table1", "hydra.launcher.n_jobs=4").hydra.launcher.n_jobs == 4
    # each job composes exactly one row preset on top of table1
    job = _compose("+experiment@_global_=row5_nnmpc_sl_rate_d9_72", "experiment=table1")
    assert (job.row, job.lookahead.d_la, job.action.name) == (
        "row5_nnmpc_sl_rate_d9_72",
        9.72,
        "delta_rate",
    )


def test_default_launcher_is_basic_and_tracking_is_sqlite(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    cfg = _compose()
    assert cfg.hydra.launcher._target_.endswith("BasicLauncher")
    assert cfg.tracking.uri == "sqlite:///mlflow.db"
    assert cfg.hydra.callbacks.mlflow_sweep._target_ == "mpcil.app.callbacks.MLflowSweepCallback"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://mlflow.example:5000")
    assert _compose().tracking.uri == "http://mlflow.example:5000"


def test_overrides_reach_the_objects_and_the_params() -> None:
    """Overriding a value changes what is built, the logged params and the resume hash alike."""
    from mpcil.config.build import _container
    from mpcil.tracking import config_hash

    base = _compose("budget=smoke")
    cfg = _compose(
        "policy=mpc",
        "algo=bc_sc",
        "action=delta_rate",
        "lookahead.d_la=15",
        "plant=bicycle",
        "policy.backend=casadi",
        "seed=3",
        "budget=smoke",
        "budget.ol_epochs=3",
        "policy.lr=3e-4",
        "policy.mpc.lane_penalty_l1=50",
        "model.mass=1500",
    )
    row = build_row(cfg)
    assert (row.budget.ol_epochs, row.budget.sc_epochs, row.seed) == (3, 1, 3)
    assert list(row.stages) == ["bc", "sc"]
    assert row.plant.params.mass == 1500.0  # plant=bicycle is f: the top-level model's car
    assert row.stages["sc"].model_params.mass == 1500.0
    kw = row.policy.keywords
    assert (kw["backend"], kw["lr"], kw["d_la"], kw["action"]) == (
        "casadi",
        3e-4,
        15.0,
        "delta_rate",
    )
    assert kw["mpc"]["lane_penalty_l1"] == 50 and kw["mpc"]["vehicle"]["mass"] == 1500.0
    p = row.params
    assert (
        p["policy"],
        p["algo"],
        p["action"],
        p["d_la"],
        p["plant"],
        p["backend"],
        p["seed"],
        p["budget"],
    ) == ("mpc", "bc_sc", "delta_rate", 15.0, "bicycle", "casadi", 3, "smoke")
    assert (
        p["budget.ol_epochs"],
        p["policy.lr"],
        p["policy.mpc.lane_penalty_l1"],
        p["model.mass"],
    ) == (3, 3e-4, 50, 1500.0)
    assert "plant.params" not in p and "policy.action" not in p  # interpolations: logged once
    key = config_hash(_container(cfg))
    assert key != config_hash(_container(base))
    assert config_hash(_container(_compose("budget=smoke", "budget.ol_epochs=3"))) != config_hash(
        _container(base)
    )


def test_learning_rate_override_reaches_the_optimizer() -> None:
    from mpcil.core.track import Track
    from mpcil.experiment.pipeline import call_with

    row = build_row(_compose("experiment=row1_nn_bc", "policy.lr=3e-4", "policy.hidden=[8,4]"))
    policy = call_with(row.policy, track=Track.paper(), demos=None)
    groups = policy.configure_optimizers().param_groups
    assert [g["lr"] for g in groups] == [3e-4]
    assert [layer.out_features for layer in policy.net.layers] == [8, 4, 1]


def test_relative_demos_path_resolves_against_launch_dir(tmp_path: Path) -> None:
    from mpcil.demos import load_demos

    laps = tmp_path / "laps.csv"
    demos = load_demos("synthetic", n_laps=1, progress=False)
    from mpcil.demos.file import write_demos_file

    write_demos_file(demos, laps)
    row = build_row(
        _compose("experiment=human", "demos=file", "demos.path=laps.csv"), base_dir=tmp_path
    )
    assert row.demos.path == laps.resolve() and row.params["demos"] == "file"


@pytest.mark.parametrize(
    ("overrides", "needles"),
    [
        (["policy=nn", "action=delta_rate"], ["policy=nn", "action=delta_rate", "delta"]),
        (["lookahead.d_la=0"], ["lookahead.d_la=0", "> 0"]),
        (["lookahead.d_la=-9.72"], ["lookahead.d_la=-9.72", "> 0"]),
        (["lookahead.d_la=far"], ["lookahead.d_la='far'", "> 0"]),
        (["lookahead.d_la=5000"], ["lookahead.d_la=5000", "at most 200 steps"]),
        (["policy=human"], ["policy=human", "trains nothing", "accepted: algo=none"]),
        (["policy=human", "algo=bc"], ["policy=human", "bc"]),
        (["policy=mpc", "algo=sl"], ["algo stage sl", "policy=mpc", "bc, sc, bc_sc"]),
        (["policy=nn", "algo=sl_sc", "action=delta"], ["algo stage sl", "policy=nn"]),
        (["policy.backend=osqp"], ["policy.backend='osqp'", "casadi", "qp"]),
        (["+policy.kind=transformer"], ["policy.kind", "unknown key", "accepted: action"]),
        (["action.name=torque"], ["action.name='torque'", "delta, delta_rate"]),
        (["+plant.carsim=1"], ["plant.carsim", "unknown key", "steer_rate_limit"]),
        (["plant.steer_lag=-1"], ["plant", "steer_lag"]),
        (["plant=commonroad", "plant.threads=0"], ["plant (CommonRoadPlant)", "threads", ">= 1"]),
        (["plant.threads=0"], ["plant:", "pacejka threads", ">= 1", "got 0"]),
        (["plant=commonroad", "plant.vehicle=tesla"], ["unknown vehicle 'tesla'", "accepted"]),
        (["plant=commonroad", "plant.substep=0.02"], ["substep must be <= "]),
        (["budget.ol_epochs=1.5"], ["budget.ol_epochs", "1.5", "integer"]),
        (["budget.ol_epochs=0"], ["budget", "ol_epochs", "positive integer"]),
        (["seed=-1"], ["seed=-1", "[0, 4294967296)"]),
        (["seed=4294967296"], ["seed=4294967296", "[0, 4294967296)"]),
        (["demos.n_laps=0"], ["demos.n_laps=0", ">= 1"]),
        (["+demos.driver.reaction=0.2"], ["unknown driver parameters", "reaction"]),
        (["demos=file"], ["demos=file", "demos.path"]),
        (
            ["demos=file", "demos.path=/nonexistent/laps.csv"],
            ["/nonexistent/laps.csv", "no such file"],
        ),
        (["+algo.stages.rl._target_=mpcil.algos.Reinforce"], ["algo.stages.rl", "cannot import"]),
        (
            ["algo=bc", "+algo.stages.l1._target_=mpcil.algos.BehaviouralCloning"],
            ["algo stage 'l1'", "named 'bc'", "label must be the objective's name"],
        ),
        (["threads=0"], ["threads=0", ">= 1"]),
        (["objective.direction=up"], ["objective.direction='up'", "maximize, minimize"]),
        (["policy.mpc.horizon_rounding=up"], ["horizon rounding", "ceil"]),
    ],
)
def test_impossible_values_are_rejected_with_clear_messages(
    overrides: list[str], needles: list[str]
) -> None:
    cfg = _compose(*overrides)
    with pytest.raises(ConfigError) as err:
        validate(cfg)
    message = str(err.value)
    assert "\n" not in message
    for needle in needles:
        assert needle in message, (needle, message)


@pytest.mark.parametrize(
    ("argv", "needles"),
    [
        (["policy=foo"], ["policy=foo: no such option", "accepted: human, mpc, nn, nnmpc"]),
        (["policy.foo=1"], ["policy.foo: no such config key", "accepted keys of policy", "lr"]),
        (["+budget.ol_epochs=5"], ["budget.ol_epochs is already a config key", "without '+'"]),
        (["budget.ol_epochs=abc"], ["budget.ol_epochs", "'abc'", "integer"]),
        (["experiment=table1"], ["experiment=table1 is a sweep", "-m"]),
        (["algo.stages=[sc]"], ["algo.stages=[sc]", "Cannot merge"]),
        (["-m", "lookahead.d_la=-3,15"], ["job 0 of 2 (lookahead.d_la=-3)", "> 0"]),
        (["-m", "policy=nnmcp,nn"], ["policy=nnmcp: no such option"]),
        (
            ["-m", "seed=0,1", "lookahead.d_la=interval(9,300)"],
            ["lookahead.d_la=300", "at most 200 steps"],
        ),
    ],
)
def test_command_line_preflight_names_the_job_and_the_key(
    argv: list[str], needles: list[str]
) -> None:
    with pytest.raises(ConfigError) as err:
        check_command_line(argv)
    message = str(err.value)
    assert "\n" not in message
    for needle in needles:
        assert needle in message, (needle, message)


def test_preflight_counts_every_job_of_a_sweep() -> None:
    assert check_command_line(["budget=smoke"]) == 1
    assert check_command_line(["-m", "experiment=table1", "seed=0,1"]) == 18  # 9 rows x 2
    assert check_command_line(["-m", "policy=nn,mpc", "algo=bc", "action=delta"]) == 2
    # a command that prints the config is checked as its launch would be
    with pytest.raises(ConfigError, match=r"^seed=-1 must be an integer"):
        check_command_line(["--cfg", "job", "seed=-1"])
    assert check_command_line(["--cfg", "job", "budget=smoke"]) == 1
    # Hydra runs one mode: two are one line here, not its ValueError's traceback
    with pytest.raises(ConfigError, match=r"^--cfg and -m do not combine; accepted: one of -m,"):
        check_command_line(["-m", "--cfg", "job", "seed=0,1"])
    # --help and --info only compose (an override that does not is mpcil's line); --version
    # and shell completion are not about the config
    assert check_command_line(["--help", "seed=-1"]) == 0
    assert check_command_line(["--info", "searchpath", "budget=smoke"]) == 0
    with pytest.raises(ConfigError, match="did you mean plant.steer_lag"):
        check_command_line(["--help", "plant.steer_lage=1"])
    assert check_command_line(["--version", "plant.steer_lage=1"]) == 0


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["seed=abc"], "seed: 'abc' is not an integer (expected an integer; used as policy.seed)"),
        (
            ["policy=mpc", "algo=bc", "action=delta", "seed=1.5"],
            "seed=1.5 must be an integer in [0, 4294967296)",
        ),
        (["plant.steer_lag=abc"], "plant.steer_lag: 'abc' is not a number (expected a number)"),
    ],
)
def test_a_bad_value_is_named_by_the_key_the_user_typed(argv: list[str], expected: str) -> None:
    """``seed=abc`` reaches the policy through ``policy.seed: ${seed}``: the error names ``seed``
    (it used to say ``policy.seed``, a key the user never typed), and still says where it went."""
    with pytest.raises(ConfigError) as err:
        check_command_line(argv)
    assert str(err.value) == expected


def test_typed_key_follows_interpolations() -> None:
    from mpcil.config.build import typed_key

    raw = {"seed": 0, "a": {"b": "${seed}", "c": "${a.b}", "d": "x ${seed}"}, "l": ["${seed}"]}
    assert typed_key(raw, "a.b") == "seed" and typed_key(raw, "a.c") == "seed"
    assert typed_key(raw, "l.0") == "seed"
    assert typed_key(raw, "a.d") == "a.d"  # not a plain interpolation: its own key
    assert typed_key(raw, "seed") == "seed" and typed_key(raw, "nope.x") == "nope.x"
    assert typed_key({"a": "${b}", "b": "${a}"}, "a") == "b"  # a cycle ends


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (
            ["plant.steer_lage=0.1"],
            "plant.steer_lage: no such config key (did you mean plant.steer_lag or "
            "plant.steer_rate_limit?); accepted keys of plant: _target_, mass,",
        ),
        (
            ["plnt.steer_lag=0.1"],
            "plnt.steer_lag: no such config key (did you mean plant?); accepted keys of the "
            "config: row, seed,",
        ),
        (
            ["policy.mpc.lane_penalty_l3=1"],
            "policy.mpc.lane_penalty_l3: no such config key (did you mean "
            "policy.mpc.lane_penalty_l2 or policy.mpc.lane_penalty_l1?); accepted keys of "
            "policy.mpc: lane_penalty_l1,",
        ),
        (
            ["plant=pacejak"],
            "plant=pacejak: no such option (did you mean pacejka?); accepted: bicycle, ",
        ),
        (
            ["+plant.steer_lage=0.1"],
            "plant.steer_lage: unknown key for mpcil.plants.PacejkaPlant (did you mean "
            "steer_lag or steer_rate_limit?); accepted: v_x,",
        ),
    ],
)
def test_an_unknown_key_names_its_close_matches(argv: list[str], expected: str) -> None:
    """Not Hydra's hint, which would have the typo appended ("To append to your config use
    +plant.steer_lage=0.1"): the key, the close matches among its node's keys, what is there."""
    with pytest.raises(ConfigError) as err:
        check_command_line(argv)
    message = str(err.value)
    assert message.startswith(expected) and "\n" not in message
    assert "To append" not in message and "+plant" not in message


def test_a_job_is_composed_once_read_only_and_per_hydra_context() -> None:
    from omegaconf import OmegaConf
    from omegaconf.errors import ReadonlyConfigError

    from mpcil.config.preflight import compose_job, compose_or_explain

    job = ["+experiment@_global_=row1_nn_bc", "seed=3"]
    cfg = compose_job(job)
    assert compose_job(list(job)) is cfg  # the same composition, not a second one
    assert OmegaConf.to_container(cfg) == OmegaConf.to_container(compose_or_explain(job))
    with pytest.raises(ReadonlyConfigError):
        cfg.seed = 4  # shared by the preflight and the findings: nobody may change it
    with pytest.raises(ConfigError, match="no_such_key"):
        compose_job(["no_such_key=1"])
    with initialize_config_dir(str(CONF), version_base="1.3"):  # as inside a running app
        assert compose_job(job) is not cfg


def test_the_old_params_had_the_duplicates_this_check_finds() -> None:
    """The check itself: the params as logged before (aliases and class paths kept)."""
    params = row_params(_compose("experiment=row8_nnmpc_sl_sc_rate_d9_72"))
    old = {
        **params,
        "action.name": "delta_rate",
        "lookahead.d_la": 9.72,
        "policy.backend": "qp",
        "demos.n_laps": 10,
        "demos.seed": 0,
        "data.action": "delta_rate",
        "policy._target_": "mpcil.policies.NNMPCPolicy",
    }
    assert set(duplicates(old)) == {
        ("action", "action.name"),
        ("action", "data.action"),
        ("d_la", "lookahead.d_la"),
        ("backend", "policy.backend"),
        ("demos_laps", "demos.n_laps"),
        ("demos_seed", "demos.seed"),
        ("seed", "demos.seed"),  # the value 0 twice as well
    }
    assert targets(old) == ["policy._target_"]


@pytest.mark.parametrize(
    "overrides",
    [
        *[(f"experiment={r}",) for r in sorted(PRESET_ROWS)],
        ("experiment=row9_nn_dagger",),
        ("plant=bicycle", "policy.backend=casadi"),
        ("experiment=human", "demos=file", "demos.path=laps.csv"),
    ],
)
def test_params_hold_each_config_value_once_and_no_class_paths(overrides) -> None:
    """No ``_target_`` class paths (config.yaml has them) and no value under two keys
    (``action`` and ``action.name``); the axes still carry the aliased values."""
    cfg = _compose(*overrides)
    params = row_params(cfg)
    assert targets(params) == [] and duplicates(params) == []
    assert not set(PARAM_ALIASES) & set(params)
    assert params["action"] == cfg.action.name and params["d_la"] == cfg.lookahead.d_la
    assert params["backend"] == str(cfg.policy.get("backend") or "none")
    assert params["demos_seed"] == cfg.demos.get("seed", "file")
    assert params["demos_laps"] == cfg.demos.get("n_laps", "file")
    assert params["budget.ol_epochs"] == cfg.budget.ol_epochs  # every other value, as before
