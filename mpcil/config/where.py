"""The ``--where PARAM=VALUE`` filters of the reading apps, checked against the runs there are.

    check_where(where, [run.params for run in finished], param_matches)

A filter on a param no run has (``--where budgte=smoke``), or filters that keep no run, are a
``ValueError`` of one line naming the filter, the close matches and what is accepted (the
params the runs have, or the values a param takes); ``python -m mpcil.table`` and
``python -m mpcil.findings`` exit 2 on it instead of printing an empty report. Plain Python.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

from mpcil.config.check import did_you_mean

__all__ = ["ALWAYS_KNOWN", "check_where"]

ALWAYS_KNOWN = ("condition",)
"""Params a filter may name even if no run logged them (older runs are ``baseline``)."""

MAX_LISTED = 12
"""Values (or combinations) listed in a message before the rest are counted."""

Matcher = Callable[[dict[str, str], str, str], bool]


def _listed(items: Sequence[str]) -> str:
    shown = ", ".join(items[:MAX_LISTED])
    more = len(items) - MAX_LISTED
    return f"{shown} (and {more} more)" if more > 0 else shown


def _filters(where: Mapping[str, str]) -> str:
    return " ".join(f"--where {k}={v}" for k, v in where.items())


def check_where(
    where: Mapping[str, str], params: Sequence[dict[str, str]], matches: Matcher
) -> None:
    """Raise ``ValueError`` unless every filter names a known param and together they keep a run.

    Args:
        where: the ``--where`` filters, param -> value.
        params: the params of every run the filters choose from (FINISHED row runs).
        matches: ``matches(run_params, key, value)``, the app's own test of one filter.

    Raises:
        ValueError: one line: an unknown param (the accepted params, close matches first), a
            value no run has (the values there are), or filters that only keep runs apart
            (the combinations there are).
    """
    if not where:
        return
    known = sorted({str(k) for p in params for k in p} | set(ALWAYS_KNOWN))
    for key, value in where.items():
        if key not in known:
            axes = [k for k in known if "." not in k]
            dotted = [k for k in known if "." in k]
            accepted = ", ".join(axes)
            if dotted:
                accepted += f", or one of {len(dotted)} config keys such as {dotted[0]}"
            raise ValueError(
                f"--where {key}={value}: no run has a param {key!r}{did_you_mean(key, known)}; "
                f"accepted: {accepted}"
            )
    for key, value in where.items():
        if not any(matches(p, key, value) for p in params):
            values = sorted({str(p.get(key, "")) for p in params} - {""})
            raise ValueError(
                f"--where {key}={value}: no FINISHED row run matches{did_you_mean(value, values)}; "
                f"accepted values of {key}: {_listed(values) or 'none'}"
            )
    if not any(all(matches(p, k, v) for k, v in where.items()) for p in params):
        combos = sorted({" ".join(f"{k}={p.get(k, '') or 'none'}" for k in where) for p in params})
        raise ValueError(
            f"{_filters(where)}: each matches runs, but no FINISHED row run matches them all; "
            f"accepted combinations: {_listed(combos)}"
        )
