"""``demos=synthetic``: the calibrated human driver drives the plant; the laps are cached on disk.

The cache key is the full config: the track's knots, the plant's name and parameters, the
driver's parameters, seed, number of laps, the recording steps, and the code version (mpcil's
version plus a hash of the driver's and the plant's source). Anything that changes the data
changes the key, so a cached file is only ever reused for exactly the same laps.
"""

from __future__ import annotations

import hashlib
import inspect
from pathlib import Path
from typing import Any

import mpcil
from mpcil.core.track import Track
from mpcil.core.vehicle import DT
from mpcil.demos import cache as _cache
from mpcil.demos.base import Demonstrations
from mpcil.human import driver as _driver
from mpcil.human import laps as _laps
from mpcil.human import param_set as _param_set
from mpcil.human import params as _params
from mpcil.human import two_point as _two_point
from mpcil.human import two_point_params as _two_point_params
from mpcil.human.driver import INTERNAL_DT
from mpcil.human.families import DEFAULT_FAMILY, family, family_of
from mpcil.human.params import calibrated_params
from mpcil.plants import Plant, make_plant


def _source_hash(*objects: Any) -> str:
    h = hashlib.sha256()
    for obj in objects:
        try:
            h.update(Path(inspect.getsourcefile(obj) or "").read_bytes())
        except (OSError, TypeError):
            h.update(repr(obj).encode())
    return h.hexdigest()[:16]


def generation_config(
    track: Track, plant: Any, params: Any, n_laps: int, seed: int
) -> dict[str, Any]:
    """Everything the generated laps depend on (the cache key is its hash).

    Args:
        track: the road.
        plant: the plant driven.
        params: the driver's parameters (their class names the driver family).
        n_laps: laps driven.
        seed: the driver's seed.

    Returns:
        The configuration; a driver family other than ``donges`` adds ``"family"`` and its
        modules' source to the code hash.
    """
    modules: tuple[Any, ...] = (_driver, _params, _laps, _param_set)
    extra: dict[str, Any] = {}
    if family_of(params).name != DEFAULT_FAMILY:
        extra = {"family": family_of(params).name}
        modules = (*modules, _two_point, _two_point_params)
    return {
        "kind": "synthetic",
        "track": {
            "knots_sigma": track.knots_sigma.tolist(),
            "knots_kappa": track.knots_kappa.tolist(),
            "lane_width": track.lane_width,
        },
        "plant": plant.describe(),
        "plant_class": f"{type(plant).__module__}.{type(plant).__qualname__}",
        "driver": params.as_dict(),
        "seed": int(seed),
        "n_laps": int(n_laps),
        "internal_dt": INTERNAL_DT,
        "record_dt": DT,
        "code": {"mpcil": mpcil.__version__, "source": _source_hash(*modules, type(plant))},
        **extra,
    }


def generate(
    track: Track,
    plant_name: "str | Plant" = "pacejka",
    n_laps: int = 10,
    seed: int = 0,
    params: Any = None,
    progress: bool = True,
    plant_kwargs: dict[str, Any] | None = None,
    cache: bool = True,
    cache_dir: str | Path | None = None,
    calibration: str | None = None,
    driver: str = DEFAULT_FAMILY,
) -> Demonstrations:
    """``n_laps`` laps of the synthetic human on ``plant_name`` (made once, then read from cache).

    Args:
        track: the road.
        plant_name: a registered plant (``mpcil.plants.PLANTS``) or a plant object.
        n_laps: laps to drive (paper: 10), each from sigma = 0 to the road's end.
        seed: seed of the driver's randomness.
        params: driver parameters of the family ``driver`` (or a dict of overrides on its
            calibrated set); ``None``: the calibrated set for ``plant_name``.
        progress: show a tqdm bar while simulating.
        plant_kwargs: keyword arguments of the plant (its parameters).
        cache: read/write the on-disk cache (``$MPCIL_CACHE/demos`` or ``~/.cache/mpcil/demos``).
        cache_dir: override the cache directory.
        calibration: key of the calibration entry in ``mpcil/resources/human_params.json``
            (e.g. ``"pacejka@rate-limited"``); ``None``: the one made on this plant with these
            parameters, else the plant's own entry with a warning naming the differing
            parameters (:func:`mpcil.human.params.calibration_key`; docs/human.md).
        driver: the driver family (:mod:`mpcil.human.families`: ``donges``, ``two_point``).
    """
    if int(n_laps) < 1:
        raise ValueError(f"n_laps must be >= 1, got {n_laps}")
    if isinstance(plant_name, Plant):  # a plant object (what the app passes)
        plant = plant_name
        plant_name = plant.name
    else:
        plant = make_plant(plant_name, track, **(plant_kwargs or {}))
    fam = family(driver)
    if params is None or isinstance(params, dict):
        calibrated = calibrated_params(
            plant_name, plant_config=plant.describe(), entry=calibration, family=fam.name
        )
        params = calibrated if params is None else calibrated.with_values(**params)
    if family_of(params) is not fam:
        raise ValueError(f"{type(params).__name__} are not parameters of the {fam.name} driver")
    params = params.validate()
    config = generation_config(track, plant, params, n_laps, seed)
    key = _cache.cache_key(config)
    path = _cache.cache_dir(cache_dir) / f"{key}.npz"
    if cache:
        hit = _cache.load(path, track)
        if hit is not None:
            hit.meta["cache"] = {"hit": True, "path": str(path)}
            return hit
    laps = fam.driver(plant, params).drive(n_laps=n_laps, seed=seed, progress=progress)
    if fam.name != DEFAULT_FAMILY:
        for lap in laps:  # the labeller of DAgger drives with the parameters of the laps
            lap.meta["driver_params"] = params.as_dict()
    source = f"synthetic:{plant_name}:seed{seed}"
    if fam.name != DEFAULT_FAMILY:
        source = f"synthetic:{fam.name}:{plant_name}:seed{seed}"
    demos = Demonstrations(laps, track, source=source, meta={"config": config, "cache_key": key})
    if cache:
        _cache.save(demos, path, config)
    demos.meta["cache"] = {"hit": False, "path": str(path) if cache else None}
    return demos
