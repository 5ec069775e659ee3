"""What the parameter sets of every driver family share (docs/human.md): conversion to and from
a mapping of floats (a calibration entry's ``params``), copies with values replaced, and the
range checks of :meth:`validate`.

A family's parameters are a frozen dataclass deriving from :class:`ParamSet` with a class
attribute ``LABEL``, the name its errors give them (e.g. ``"driver"``).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import asdict, fields, replace
from typing import Any, ClassVar, TypeVar

P = TypeVar("P", bound="ParamSet")


class ParamSet:
    """Mapping conversion and range checks of a family's parameter dataclass (module docstring)."""

    LABEL: ClassVar[str] = "driver"

    def as_dict(self) -> dict[str, float]:
        """Every parameter by field name, as floats (the ``params`` of a calibration entry).

        Returns:
            A mapping that :meth:`from_dict` turns back into these parameters.
        """
        return {k: float(v) for k, v in asdict(self).items()}  # type: ignore[call-overload]

    @classmethod
    def from_dict(cls: type[P], values: dict[str, Any]) -> P:
        """Build from a mapping; unknown keys are an error that lists the accepted ones.

        Args:
            values: parameter name -> value (in the field's unit: s, m, rad, ...); fields not
                given keep their nominal values.

        Returns:
            The parameters (not yet validated: see ``validate``).

        Raises:
            ValueError: a key is not a parameter name.
        """
        names = {f.name for f in fields(cls)}  # type: ignore[arg-type]
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(f"unknown {cls.LABEL} parameters {unknown}; accepted: {sorted(names)}")
        return cls(**{k: float(v) for k, v in values.items()})

    def with_values(self: P, **values: float) -> P:
        """A copy with the given parameters replaced (the calibrator's candidate points).

        Args:
            **values: parameter name -> new value, in the field's unit.

        Returns:
            New parameters; this instance is unchanged.
        """
        return replace(self, **values)  # type: ignore[type-var]

    def check_ranges(self, positive: Iterable[str], non_negative: Iterable[str]) -> None:
        """Raise ``ValueError`` (one line naming the parameter) if one is out of its range.

        Args:
            positive: names of the parameters that must be > 0.
            non_negative: names of the parameters that must be >= 0.

        Raises:
            ValueError: a parameter is not in its range.
        """
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(
                    f"{self.LABEL} parameter {name} must be > 0, got {getattr(self, name)}"
                )
        for name in non_negative:
            if not getattr(self, name) >= 0:
                raise ValueError(
                    f"{self.LABEL} parameter {name} must be >= 0, got {getattr(self, name)}"
                )
