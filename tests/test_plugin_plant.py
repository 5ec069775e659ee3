"""The example plugin plugins/mpcil-kinematic-plant: the kinematic plant's dynamics against known
answers (imported from the source tree), then the package installed as a user would (``pip
install`` of a copy into a fresh venv) and checked in fresh processes: Hydra composes
``plant=kinematic`` through the package's search-path plugin, the plant instantiates and steps,
its metric is discovered; without the package, ``plant=kinematic`` does not compose."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from _venv import Venv, help_args

from mpcil.core.track import Track
from mpcil.core.vehicle import V_X

REPO = Path(__file__).resolve().parents[1]
PLUGIN = REPO / "plugins" / "mpcil-kinematic-plant"
sys.path.insert(0, str(PLUGIN))  # the library code is testable without installing
from mpcil_kinematic_plant import KinematicPlant, peak_lateral_acceleration  # noqa: E402

sys.path.remove(str(PLUGIN))

STRAIGHT = Track(np.array([0.0, 5000.0]), np.array([0.0, 0.0]), name="straight")


def hold(
    plant: KinematicPlant,
    x: np.ndarray,
    u: float,
    steps: int,
    action: str = "delta",
    dt: float = 0.1,
) -> list[np.ndarray]:
    """States after each of ``steps`` steps with the control ``u`` held."""
    out = []
    for _ in range(steps):
        x = plant.step(x, np.full(x.shape[0], u), action, dt)
        out.append(x)
    return out


def circumradius(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    """Radius of the circle through three points of the plane."""
    ab, bc, ca = np.linalg.norm(b - a), np.linalg.norm(c - b), np.linalg.norm(a - c)
    cross = (b - a)[0] * (c - a)[1] - (b - a)[1] * (c - a)[0]
    return float(ab * bc * ca / (2.0 * abs(cross)))


# ---------------------------------------------------------------------- dynamics, known answers
@pytest.mark.parametrize("lr", [0.0, 1.578])
@pytest.mark.parametrize("delta", [0.05, -0.02])
def test_steady_circle_on_a_straight_road(lr, delta):
    """Wheel angle held: the CoG runs on a circle of radius sqrt(lr^2 + (L/tan delta)^2), i.e.
    curvature tan(delta)/L for lr = 0; r = v_x tan(delta)/L, beta = atan(lr tan(delta)/L),
    a_y = v_x^2 tan(delta)/L."""
    plant = KinematicPlant(STRAIGHT, lr=lr)
    L = plant.wheelbase
    x0 = plant.initial_state(np.array([[0.0, 0.0, 0.0, 0.0, 0.0, delta]]))  # actuator at rest
    states = hold(plant, x0, delta, 150)
    # on a straight road (kappa = 0), (sigma, d) are Cartesian coordinates
    pts = [states[k][0, :2] for k in (49, 99, 149)]
    radius = math.sqrt(lr**2 + (L / math.tan(delta)) ** 2)
    assert circumradius(*pts) == pytest.approx(radius, rel=1e-9)
    if lr == 0.0:
        assert 1.0 / circumradius(*pts) == pytest.approx(abs(math.tan(delta)) / L, rel=1e-9)
    beta, r, *_ = plant.observe(states[-1])[0]
    assert r == pytest.approx(V_X * math.tan(delta) / L, rel=1e-12)
    assert beta == pytest.approx(math.atan(lr * math.tan(delta) / L), rel=1e-12, abs=1e-15)
    assert plant.lateral_acceleration(states[-1])[0] == pytest.approx(
        V_X**2 * math.tan(delta) / L, rel=1e-12
    )


def test_holds_the_centreline_of_a_circular_road():
    """On a road of curvature kappa the CoG stays on the centreline (d = 0, phi = -beta) with
    tan(delta) = L kappa / sqrt(1 - (kappa lr)^2): the CoG's circle has radius 1/kappa."""
    kappa = 1.0 / 120.0
    road = Track(np.array([0.0, 1.0, 3000.0, 3001.0]), np.array([0.0, kappa, kappa, 0.0]))
    plant = KinematicPlant(road)
    L, lr = plant.wheelbase, plant.lr
    delta = math.atan(L * kappa / math.sqrt(1.0 - (kappa * lr) ** 2))
    beta = math.atan(lr * math.tan(delta) / L)
    x0 = plant.initial_state(np.array([[0.0, 0.0, 100.0, 0.0, -beta, delta]]))
    x = hold(plant, x0, delta, 200)[-1]  # 20 s, about 280 m of arc
    sigma, d, phi = x[0, :3]
    assert abs(d) < 1e-9 and phi == pytest.approx(-beta, abs=1e-12)
    # sigma_dot = v_x / cos(beta) on the centreline
    assert sigma - 100.0 == pytest.approx(20.0 * V_X / math.cos(beta), rel=1e-12)


def test_actuator_is_a_first_order_lag():
    """Step of the command: delta(t) = delta_cmd (1 - exp(-t / steer_lag)); the command ramped
    at rate u: delta(t) = u (t - tau (1 - exp(-t / tau)))."""
    tau = 0.08
    plant = KinematicPlant(STRAIGHT, steer_lag=tau)
    x0 = plant.initial_state(np.zeros((1, 6)))
    t = 0.1 * np.arange(1, 11)
    step = np.array([x[0, 4] for x in hold(plant, x0, 0.1, 10)])
    # RK4 (10 substeps of 0.01 s per step) of y' = -y / tau multiplies y by R(-h / tau) per
    # substep, R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24: exact; and 1e-6 close to the ODE
    z = -0.01 / tau
    rk4 = 1.0 + z + z**2 / 2 + z**3 / 6 + z**4 / 24
    np.testing.assert_allclose(step, 0.1 * (1.0 - rk4 ** (10 * np.arange(1, 11))), rtol=1e-13)
    np.testing.assert_allclose(step, 0.1 * (1.0 - np.exp(-t / tau)), rtol=0, atol=1e-7)
    ramp = hold(plant, x0, 0.2, 10, action="delta_rate")
    np.testing.assert_allclose([x[0, 3] for x in ramp], 0.2 * t, rtol=1e-12)  # the command
    np.testing.assert_allclose(
        [x[0, 4] for x in ramp], 0.2 * (t - tau * (1.0 - np.exp(-t / tau))), rtol=0, atol=1e-7
    )


def test_steering_rate_limit_and_command_clip():
    """With a rate limit the wheel first ramps at exactly the limit; the command is clipped to
    +-max_wheel_angle."""
    plant = KinematicPlant(STRAIGHT, steer_lag=0.08, steer_rate_limit=0.8, max_wheel_angle=0.3)
    x0 = plant.initial_state(np.zeros((1, 6)))
    wheel = [x[0, 4] for x in hold(plant, x0, 0.5, 40, dt=0.05)]
    # (0.3 - 0.8 t) / 0.08 > 0.8 until the wheel is 0.064 rad from 0.3: a ramp up to t = 0.295 s
    np.testing.assert_allclose(wheel[:5], 0.8 * 0.05 * np.arange(1, 6), rtol=1e-12)
    assert wheel[-1] == pytest.approx(0.3, abs=1e-9)  # clipped, not 0.5


def test_lateral_acceleration_is_the_derivative_of_the_motion():
    """a_y = d v_y / dt + r v_x during an actuator transient: v_y = v_x tan(beta) from the
    observations, differentiated by a 2nd-order one-sided difference over 1e-4 s steps (a plant
    only steps forward). Row 0 is past its rate limit, row 1 still on it."""
    plant = KinematicPlant(STRAIGHT, steer_rate_limit=0.8)
    x = plant.initial_state(np.array([[0.0, 0.0, 0.0, 0.1, 0.02, 0.02], [0, 0, 0, 0, 0, 0.05]]))
    x = plant.step(x, np.array([0.1, -0.05]), "delta", 0.03)
    assert abs(plant._actuator_rate(x[:, 3], x[:, 4])[1]) == 0.8  # row 1 on the limit
    assert abs(plant._actuator_rate(x[:, 3], x[:, 4])[0]) < 0.8
    h, u = 1e-4, x[:, 3]
    v_y = lambda s: plant.v_x * np.tan(plant.observe(s)[:, 0])  # noqa: E731
    x1 = plant.step(x, u, "delta", h)
    x2 = plant.step(x1, u, "delta", h)
    dvy = (-3.0 * v_y(x) + 4.0 * v_y(x1) - v_y(x2)) / (2.0 * h)
    expected = dvy + plant.observe(x)[:, 1] * plant.v_x
    np.testing.assert_allclose(plant.lateral_acceleration(x), expected, rtol=1e-5)


def test_batch_rows_are_independent_and_observation_layout():
    rng = np.random.default_rng(0)
    track = Track.paper()
    plant = KinematicPlant(track)
    s0 = np.column_stack(
        [
            np.zeros((5, 2)),
            rng.uniform(0, track.length - 100, 5),
            rng.normal(0, 0.5, 5),
            rng.normal(0, 0.01, 5),
            rng.normal(0, 0.01, 5),
        ]
    )
    x = plant.initial_state(s0)
    np.testing.assert_array_equal(plant.observe(x)[:, 2:], s0[:, 2:])
    np.testing.assert_array_equal(plant.wheel_angle(x), s0[:, 5])
    u = rng.normal(0, 0.02, 5)
    batch = plant.step(x, u, "delta_rate")
    for i in range(5):
        np.testing.assert_allclose(
            plant.step(x[i : i + 1], u[i : i + 1], "delta_rate"),
            batch[i : i + 1],
            rtol=0,
            atol=1e-14,
        )
    assert plant.observe(batch).shape == (5, 6) and np.all(np.isfinite(batch))
    assert plant.describe()["name"] == "kinematic" and plant.steering_ratio == 15.5


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"wheelbase": 0.0}, "wheelbase=0.0"),
        ({"steer_lag": -0.1}, "steer_lag=-0.1"),
        ({"steer_rate_limit": 0.0}, "steer_rate_limit=0.0"),
        ({"lr": 3.0}, "lr=3.0 m; accepted: 0 <= lr <= wheelbase"),
        ({"max_wheel_angle": 2.0}, "accepted: 0 < max_wheel_angle < pi/2"),
        ({"v_x": float("nan")}, "v_x=nan"),
    ],
)
def test_bad_parameters_name_the_key(kwargs, match):
    with pytest.raises(ValueError, match=match):
        KinematicPlant(STRAIGHT, **kwargs)


def test_bad_state_and_action():
    plant = KinematicPlant(STRAIGHT)
    with pytest.raises(ValueError, match=r"shape \(B, 5\).*initial_state"):
        plant.step(np.zeros((2, 6)), np.zeros(2), "delta")
    with pytest.raises(ValueError, match="accepted: delta, delta_rate"):
        plant.step(np.zeros((2, 5)), np.zeros(2), "torque")


def test_peak_lateral_acceleration_known_answer():
    lap = SimpleNamespace(a_y=np.array([0.1, -2.5, 1.0]))
    assert (
        peak_lateral_acceleration(
            SimpleNamespace(rollouts=[lap, SimpleNamespace(a_y=np.array([2.0]))])
        )
        == 2.5
    )
    with pytest.raises(ValueError, match="finite a_y"):
        peak_lateral_acceleration(SimpleNamespace(rollouts=[SimpleNamespace(a_y=[np.nan])]))


# ---------------------------------------------------------------------- installed, fresh process
@pytest.fixture(scope="module")
def plugin_venv(tmp_path_factory) -> Venv:
    """A fresh venv (seeing mpcil and its dependencies) with a copy of the package installed."""
    root = tmp_path_factory.mktemp("kinematic")
    src = root / "mpcil-kinematic-plant"
    shutil.copytree(PLUGIN, src, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    venv = Venv(root / "venv")
    venv.pip_install(src)
    return venv


COMPOSE = textwrap.dedent("""
    import json, sys
    import numpy as np
    from hydra import compose, initialize_config_module
    from hydra.utils import instantiate
    from omegaconf import OmegaConf
    from mpcil.core.track import Track

    from hydra.core.global_hydra import GlobalHydra

    with initialize_config_module("mpcil.conf", version_base="1.3"):
        cfg = compose("config", overrides=sys.argv[1:])
        sources = [(s.provider, s.full_path())
                   for s in GlobalHydra.instance().config_loader().get_sources()]
    # Track is a dataclass: passed to instantiate() it would become a config node; bind it to
    # the partial instead
    plant = instantiate(cfg.plant, _partial_=True)(track=Track.paper())
    x = plant.initial_state(np.array([[0.0, 0.0, 10.0, 0.2, 0.0, 0.0]]))
    for _ in range(50):
        x = plant.step(x, np.array([0.01]), "delta")
    import mpcil_kinematic_plant
    print(json.dumps({"plant": OmegaConf.to_container(cfg.plant), "cls": type(plant).__name__,
                      "file": mpcil_kinematic_plant.__file__, "steer_lag": plant.steer_lag,
                      "state": x.tolist(), "sources": sources}))
""")


def test_hydra_composes_and_instantiates_plant_kinematic(plugin_venv, tmp_path):
    proc = plugin_venv.run(
        [str(plugin_venv.python), "-c", COMPOSE, "plant=kinematic", "plant.steer_lag=0.12"],
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["file"].startswith(str(plugin_venv.site_packages))  # the installed copy
    assert out["plant"]["_target_"] == "mpcil_kinematic_plant.KinematicPlant"
    assert out["cls"] == "KinematicPlant" and out["steer_lag"] == 0.12
    # the search path: mpcil's configs first, the plugin's appended after them
    providers = [p for p, _ in out["sources"]]
    assert ["mpcil-kinematic-plant", "pkg://mpcil_kinematic_plant.conf"] in out["sources"]
    assert providers.index("main") < providers.index("mpcil-kinematic-plant")
    # the installed plant steps exactly like the source tree's
    ref = KinematicPlant(Track.paper(), steer_lag=0.12)
    x = ref.initial_state(np.array([[0.0, 0.0, 10.0, 0.2, 0.0, 0.0]]))
    for _ in range(50):
        x = ref.step(x, np.array([0.01]), "delta")
    np.testing.assert_array_equal(np.array(out["state"]), x)


def test_without_the_package_plant_kinematic_does_not_compose(tmp_path):
    """The control: the test environment itself has no mpcil-kinematic-plant."""
    probe = subprocess.run(
        [sys.executable, "-c", "import mpcil_kinematic_plant"],
        cwd=tmp_path,
        capture_output=True,
        timeout=120,
    )
    if probe.returncode == 0:
        pytest.skip("mpcil-kinematic-plant is installed in the test environment itself")
    proc = subprocess.run(
        [sys.executable, "-c", COMPOSE, "plant=kinematic"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode != 0
    assert "Could not find 'plant/kinematic'" in proc.stderr
    assert "Available options" in proc.stderr and "pacejka" in proc.stderr


def test_app_composes_and_lists_the_option_and_the_metric(plugin_venv, tmp_path):
    def run(*a):
        return plugin_venv.run([str(plugin_venv.python), "-m", "mpcil.run", *a], cwd=tmp_path)

    job = run("plant=kinematic", "plant.steer_lag=0.12", "--cfg", "job")
    assert job.returncode == 0, job.stderr
    assert "plant:\n  _target_: mpcil_kinematic_plant.KinematicPlant\n" in job.stdout
    assert "  steer_lag: 0.12\n" in job.stdout
    help_ = run(*help_args())
    assert help_.returncode == 0, help_.stderr
    plant_line = next(ln for ln in help_.stdout.splitlines() if ln.startswith("plant:"))
    assert "kinematic" in [o.strip() for o in plant_line.split(":", 1)[1].split(",")]
    metrics = run("--info", "metrics")
    assert metrics.returncode == 0, metrics.stderr
    line = next(
        ln for ln in metrics.stdout.splitlines() if ln.startswith("peak_lateral_acceleration")
    )
    assert "mpcil-kinematic-plant" in line and "Peak |a_y|" in line


def test_calibrate_takes_the_apps_plant_options(plugin_venv, tmp_path):
    """The run's hint ("run python -m mpcil.human.calibrate --plant kinematic") works: the
    calibration resolves --plant through the app's config, the plugin's option included (it
    used to fail with "unknown plant 'kinematic'; accepted: bicycle, commonroad, pacejka")."""
    proc = plugin_venv.run(
        [
            str(plugin_venv.python),
            "-m",
            "mpcil.human.calibrate",
            "--plant",
            "kinematic",
            "--plant-param",
            "steer_lag=0.12",
            "--check",
            "--entry",
            "pacejka",
            "--seeds",
            "0",
            "--n-laps",
            "2",
        ],
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert proc.stdout.startswith("entry 'pacejka' on seeds 0 (loss ")
    assert "noise-free driver comes to rest:" in proc.stdout
    bad = plugin_venv.run(
        [str(plugin_venv.python), "-m", "mpcil.human.calibrate", "--plant", "kinematik"],
        cwd=tmp_path,
    )
    assert bad.returncode == 2
    assert (
        bad.stderr.strip()
        .splitlines()[-1]
        .endswith(
            "error: --plant kinematik: plant=kinematik: no such option (did you mean kinematic?); "
            "accepted: bicycle, commonroad, kinematic, pacejka"
        )
    )


def test_provenance_lists_the_plugin_package_and_its_version(plugin_venv, tmp_path):
    """What a run records in provenance.json: the installed plugin package, found both by its
    metric's entry point and by its search-path plugin's config options."""
    proc = plugin_venv.run_python(
        "import json; from mpcil.tracking.plugins import installed; print(json.dumps(installed()))",
        cwd=tmp_path,
    )
    assert json.loads(proc.stdout.strip().splitlines()[-1]) == {
        "mpcil-kinematic-plant": {
            "version": "0.1.0",
            "entry_points": ["mpcil.metrics:peak_lateral_acceleration"],
            "config": ["pkg://mpcil_kinematic_plant.conf"],
            "groups": ["plant"],
        }
    }


@pytest.mark.slow
def test_human_row_on_plant_kinematic(plugin_venv, tmp_path, mlflow_uri):
    """The Human row at budget=smoke on the installed plant (the synthetic human drives it, the
    metrics judge its laps): FINISHED, on the road, the plugin's metric in MLflow and inside
    the kinematic model's range of validity."""
    from mpcil.tracking import Tracker

    proc = plugin_venv.run(
        [
            str(plugin_venv.python),
            "-m",
            "mpcil.run",
            "experiment=human",
            "plant=kinematic",
            "budget=smoke",
            "demos.n_laps=4",
            "progress=false",
            f"tracking.uri={mlflow_uri}",
            "tracking.experiment=kinematic",
            f"hydra.run.dir={tmp_path / 'out'}",
        ],
        cwd=tmp_path,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    tracker = Tracker(mlflow_uri, "kinematic")
    (run,) = tracker.search()
    assert run.info.status == "FINISHED" and run.data.params["plant"] == "kinematic"
    m = run.data.metrics
    assert m["off_road"] == 0
    # gentle curves at 50 km/h: about 1 m/s^2, far below 0.5 mu g = 4.4 m/s^2
    assert 0.5 < m["peak_lateral_acceleration"] < 0.5 * 0.9 * 9.81
    # the run records the plugin package it depends on
    prov = tracker.client.download_artifacts(run.info.run_id, "provenance.json", str(tmp_path))
    plugins = json.loads(Path(prov).read_text())["plugins"]
    assert plugins["mpcil-kinematic-plant"]["version"] == "0.1.0"
    assert plugins["mpcil-kinematic-plant"]["groups"] == ["plant"]
