"""Where a run's demonstrations come from (group ``demos``): objects the app builds from config.

    SyntheticDemos(n_laps=10, seed=0).load(track, plant)   # the calibrated human on ``plant``
    FileDemos("my_laps.csv").load(track, plant)             # a user's own laps

Both check their arguments when built, so a bad value is a config error before any run exists,
and return :class:`mpcil.demos.base.Demonstrations` from :meth:`load`.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from mpcil.core.track import Track
from mpcil.demos.base import Demonstrations


class SyntheticDemos:
    """The synthetic human driver's laps (paper sec. 4.1: 10 laps at 10 Hz; docs/human.md).

    Args:
        n_laps: laps to drive (paper: 10).
        seed: the driver's seed (its noise and per-lap offsets), separate from the training seed.
        driver: the driver: a mapping of overrides of the default (``donges``) driver's
            parameters calibrated on the plant (:class:`mpcil.human.DriverParams` field names;
            None values and missing keys keep the calibrated value), or the name of a driver
            family (:data:`mpcil.human.families.FAMILIES`: ``donges``, ``two_point``) with its
            calibrated parameters.
        two_point: overrides of the ``two_point`` driver's calibrated parameters
            (:class:`mpcil.human.two_point_params.TwoPointParams` field names; None keeps the
            calibrated value); only with ``driver="two_point"``.
        calibration: key of the human calibration entry to start from
            (``mpcil/resources/human_params.json``, e.g. ``"pacejka@rate-limited"``: the seed-0
            calibration on the rate-limited plant of the first Table 1); ``None``: the entry
            made on this plant with these parameters, else the plant's own entry with a
            one-line warning naming the differing plant parameters (docs/human.md).
    """

    source = "synthetic"
    any_road = True  # the human drives whatever road it is given (e.g. a held-out one)

    def __init__(
        self,
        n_laps: int = 10,
        seed: int = 0,
        driver: Mapping[str, float] | str | None = None,
        calibration: str | None = None,
        two_point: Mapping[str, float] | None = None,
    ) -> None:
        if isinstance(n_laps, bool) or not isinstance(n_laps, int) or n_laps < 1:
            raise ValueError(f"demos.n_laps={n_laps!r} must be an integer >= 1 (the paper: 10)")
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**32:
            raise ValueError(f"demos.seed={seed!r} must be an integer in [0, 2^32)")
        from mpcil.human.families import DEFAULT_FAMILY, family

        if isinstance(driver, str):
            self.family = family(driver).name
            overrides: Mapping[str, Any] | None = None
        else:
            self.family = DEFAULT_FAMILY
            overrides = driver
        given = {k: v for k, v in dict(two_point or {}).items() if v is not None}
        family("two_point").params.from_dict(given)  # an unknown key: one line naming the keys
        if given and self.family != "two_point":
            raise ValueError(
                f"demos.two_point.{sorted(given)[0]} is set but demos.driver is the "
                f"{self.family} driver; accepted: demos.two_point.* with demos.driver=two_point"
            )
        if self.family == "two_point":
            overrides = given
        cls = family(self.family).params
        self.driver = {k: v for k, v in dict(overrides or {}).items() if v is not None}
        cls.from_dict({**cls().as_dict(), **self.driver}).validate()
        if calibration is not None:
            from mpcil.human.params import calibration_key

            # unknown key (or one of another family): one line listing the known
            calibration_key(entry=str(calibration), family=self.family)
        self.n_laps, self.seed = n_laps, seed
        self.calibration = None if calibration is None else str(calibration)

    def with_seed(self, seed: int, n_laps: int | None = None) -> "SyntheticDemos":
        """The same driver (parameters, calibration) with another seed: other laps.

        Args:
            seed: the seed of the laps.
            n_laps: how many laps (default: this source's).

        Returns:
            A new source; the noise ceiling's held-out laps and other drivers
            (:mod:`mpcil.metrics.ceiling`).
        """
        laps = self.n_laps if n_laps is None else n_laps
        if self.family == "donges":
            return SyntheticDemos(laps, int(seed), self.driver or None, self.calibration)
        return SyntheticDemos(
            laps, int(seed), self.family, self.calibration, two_point=self.driver or None
        )

    def load(self, track: Track, plant: Any, progress: bool = True) -> Demonstrations:
        """Drive ``plant`` on ``track`` (or read the laps from the on-disk cache).

        Args:
            track: the road the synthetic human drives.
            plant: the plant name or object it steers.
            progress: show a progress bar while the laps are driven.

        Returns:
            ``n_laps`` laps of this source's driver family, seed and calibration.
        """
        from mpcil.demos.synthetic import generate

        return generate(
            track,
            plant,
            n_laps=self.n_laps,
            seed=self.seed,
            params=self.driver or None,
            progress=progress,
            calibration=self.calibration,
            driver=self.family,
        )

    def fingerprint(self) -> dict[str, Any]:
        """What the resume key needs beyond the config (nothing: the config says it all).

        Returns:
            An empty mapping: the laps follow from the config's seed, driver and calibration.
        """
        return {}


class FileDemos:
    """A user's recorded laps, CSV or Parquet (schema and checks: docs/demos.md).

    Args:
        path: the file; a relative path is taken from the directory the command was run in.
        max_mb: largest file read, in MB (the app passes ``limits.demos_file_mb``).
        allow_constant: channels accepted although constant in every row (config
            ``demos.allow_constant``, default empty: a dead or constant ``d, phi, delta, beta,
            yaw_rate`` or ``a_y`` is refused).
    """

    source = "file"
    any_road = False  # recorded laps exist on one road only

    def __init__(
        self,
        path: str | Path,
        max_mb: float | None = None,
        allow_constant: Sequence[str] | None = None,
    ) -> None:
        from mpcil.demos.file import MAX_MB, check_allow_constant

        self.allow_constant = check_allow_constant(allow_constant)
        self.max_mb = MAX_MB if max_mb is None else float(max_mb)
        if not (self.max_mb > 0 and self.max_mb != float("inf")):
            raise ValueError(f"limits.demos_file_mb={max_mb!r} must be a number > 0 (MB)")
        p = Path(str(path)).expanduser()
        if not p.is_file():
            raise ValueError(
                f"demos.path={path}: no such file; accepted: a .csv or .parquet "
                "file of laps (docs/demos.md)"
            )
        self.path = p.resolve()
        self._data: bytes | None = None

    def _bytes(self) -> bytes:
        """The file's bytes, read once per object (so once per run) and kept: the fingerprint
        and the laps come from the same bytes even if the file is replaced meanwhile."""
        if self._data is None:
            from mpcil.demos.file import read_bytes

            self._data = read_bytes(self.path, self.max_mb, "limits.demos_file_mb=")
        return self._data

    def load(self, track: Track, plant: Any = None, progress: bool = True) -> Demonstrations:
        """Parse the laps from the bytes :meth:`fingerprint` hashed (read now if not yet).

        Args:
            track: the road the laps were driven on (their ``sigma`` must lie on it).
            plant: unused (recorded laps need no simulator); kept for the source interface.
            progress: unused, as ``plant``.

        Returns:
            The file's laps, checked as docs/demos.md describes.

        Raises:
            DemosFileError: the file cannot be used (one line: where, what, what is accepted).
        """
        from mpcil.demos.file import read_demos_file

        return read_demos_file(
            self.path,
            track,
            max_mb=self.max_mb,
            limit_option="limits.demos_file_mb=",
            data=self._bytes(),
            allow_constant=self.allow_constant,
        )

    def fingerprint(self) -> dict[str, Any]:
        """The sha256 of the bytes :meth:`load` parses: an edited file is a new config (a new
        resume key), and the key always belongs to the laps that train.

        Returns:
            ``{"demos_file_sha256": <hex digest>}``.

        Raises:
            DemosFileError: the file is larger than ``max_mb`` or cannot be read.
        """
        return {"demos_file_sha256": hashlib.sha256(self._bytes()).hexdigest()}
