"""``python -m mpcil.bench --startup``: the fixed cost of a job, launch to exit, as a user pays it.

Three figures, each the median of ``repeats`` launches of ``python -m mpcil.run`` (a new
process each, in a scratch directory whose SQLite store holds the runs):

- ``skip``: a finished row launched again (``budget=smoke``, nothing to train), launch to exit;
- ``first step``: the same row on an empty store, launch to its first optimiser step (the
  child notes the time through ``torch.optim``'s global step hook, then exits);
- ``no-op sweep``: ``-m experiment=table1 budget=smoke seed=0,1,2`` (27 jobs) launched again
  after one launch that trained them, launch to exit.

Wall time is what a user waits; CPU time (user + system of the launches and the processes they
waited for) is the steadier figure on a shared machine. Only standard-library imports here,
so the same file times any checkout of mpcil (the one ``import mpcil`` finds).
"""

from __future__ import annotations

import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROW = ("budget=smoke",)
"""The row of the skip and first-step figures: the default row at the smoke budget."""
SWEEP = ("-m", "experiment=table1", "budget=smoke", "seed=0,1,2")
"""The 27-job sweep of the no-op figure."""

_FIRST_STEP = """
import os, runpy, sys, time
from torch.optim.optimizer import register_optimizer_step_pre_hook
def _first(*_):
    with open(os.environ["MPCIL_BENCH_FIRST_STEP"], "w") as f:
        f.write(repr(time.time()))
    os._exit(0)
register_optimizer_step_pre_hook(_first)
sys.argv = ["mpcil.run", *sys.argv[1:]]
runpy.run_module("mpcil.run", run_name="__main__")
"""
"""The child of the first-step figure: ``python -m mpcil.run`` with a hook on every optimiser's
step that writes the time of the first one and exits."""


def _cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def launch(args: tuple[str, ...], cwd: Path, log: Path, code: str | None = None) -> dict[str, Any]:
    """One ``python -m mpcil.run ARGS`` (or ``python -c CODE ARGS``) in ``cwd``, timed.

    Args:
        args: the command line after the program.
        cwd: where it runs (its ``mlflow.db`` is the store).
        log: the file its output is appended to.
        code: a ``-c`` program instead of ``-m mpcil.run``.

    Returns:
        ``{"wall", "cpu", "returncode", "start"}`` (seconds; ``start`` as ``time.time()``).
    """
    head = ["-c", code] if code is not None else ["-m", "mpcil.run"]
    cpu0, start, t0 = _cpu(), time.time(), time.perf_counter()
    with open(log, "a") as out:
        rc = subprocess.run(
            [sys.executable, *head, *args], cwd=cwd, stdout=out, stderr=subprocess.STDOUT
        ).returncode
    return {
        "wall": time.perf_counter() - t0,
        "cpu": _cpu() - cpu0,
        "returncode": rc,
        "start": start,
    }


def _checked(result: dict[str, Any], what: str, log: Path) -> dict[str, Any]:
    if result["returncode"] != 0:
        raise RuntimeError(f"{what} exited {result['returncode']}; its output: {log}")
    return result


def _figure(name: str, command: str, walls: list[float], cpus: list[float]) -> dict[str, Any]:
    return {
        "figure": name,
        "command": command,
        "repeats": len(walls),
        "wall_median": statistics.median(walls),
        "wall_min": min(walls),
        "wall_max": max(walls),
        "cpu_median": statistics.median(cpus) if cpus else None,
    }


def run(repeats: int, work: Path | None = None, sweep: bool = True) -> dict[str, Any]:
    """Measure the three figures (``sweep=False``: the first two).

    Args:
        repeats: timed launches per figure.
        work: the scratch directory (kept, and its finished runs reused by a later call);
            default a temporary directory, removed after.
        sweep: measure the no-op sweep (it first trains 27 smoke jobs once if the directory's
            store does not hold them: minutes).

    Returns:
        The figures and the commands.
    """
    tmp = None
    if work is None:
        tmp = tempfile.TemporaryDirectory(prefix="mpcil-startup-")
        work = Path(tmp.name)
    work.mkdir(parents=True, exist_ok=True)
    log = work / "launches.log"
    env_note = os.environ.get("PYTHONPATH", "")
    figures = []
    try:
        row_dir = work / "row"
        row_dir.mkdir(exist_ok=True)
        _checked(launch(ROW, row_dir, log), "the row's first launch", log)  # trains if new
        runs = [_checked(launch(ROW, row_dir, log), "a skip", log) for _ in range(repeats)]
        figures.append(
            _figure(
                "skip a finished row",
                "python -m mpcil.run " + " ".join(ROW),
                [r["wall"] for r in runs],
                [r["cpu"] for r in runs],
            )
        )
        firsts, first_cpus = [], []
        for i in range(repeats):
            fresh = work / f"first{i}"
            fresh.mkdir(exist_ok=True)
            (fresh / "mlflow.db").unlink(missing_ok=True)
            stamp = fresh / "first_step.txt"
            stamp.unlink(missing_ok=True)
            os.environ["MPCIL_BENCH_FIRST_STEP"] = str(stamp)
            try:
                r = _checked(launch(ROW, fresh, log, code=_FIRST_STEP), "a first step", log)
            finally:
                os.environ.pop("MPCIL_BENCH_FIRST_STEP", None)
            if not stamp.is_file():
                raise RuntimeError(f"the row ended without an optimiser step; see {log}")
            firsts.append(float(stamp.read_text()) - r["start"])
            first_cpus.append(r["cpu"])
        figures.append(
            _figure(
                "launch to the first training step (empty store)",
                "python -m mpcil.run " + " ".join(ROW),
                firsts,
                first_cpus,
            )
        )
        if sweep:
            sweep_dir = work / "sweep"
            sweep_dir.mkdir(exist_ok=True)
            _checked(launch(SWEEP, sweep_dir, log), "the sweep's first launch", log)
            runs = [
                _checked(launch(SWEEP, sweep_dir, log), "a no-op sweep", log)
                for _ in range(repeats)
            ]
            figures.append(
                _figure(
                    "no-op rerun of a finished 27-job sweep",
                    "python -m mpcil.run " + " ".join(SWEEP),
                    [r["wall"] for r in runs],
                    [r["cpu"] for r in runs],
                )
            )
    finally:
        if tmp is not None:
            tmp.cleanup()
    return {
        "nproc": os.cpu_count(),
        "load": os.getloadavg(),
        "pythonpath": env_note,
        "repeats": repeats,
        "figures": figures,
    }


def markdown(report: dict[str, Any]) -> str:
    """The figures as a Markdown table (seconds).

    Args:
        report: the startup measurement.

    Returns:
        The Markdown text.
    """
    load = ", ".join(f"{x:.1f}" for x in report["load"])
    lines = [
        f"nproc {report['nproc']}, load average at the end {load}; medians of "
        f"{report['repeats']} launches (min-max); CPU: user + system of the launch's processes",
        "",
        "| figure | command | wall s | min-max s | CPU s |",
        "|---|---|---|---|---|",
    ]
    for f in report["figures"]:
        cpu = "" if f["cpu_median"] is None else f"{f['cpu_median']:.1f}"
        lines.append(
            f"| {f['figure']} | `{f['command']}` | {f['wall_median']:.1f} "
            f"| {f['wall_min']:.1f}-{f['wall_max']:.1f} | {cpu} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":  # the same file times another checkout: PYTHONPATH=<it> python FILE
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--store", type=Path, default=None)
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    print(markdown(run(a.repeats, a.store, sweep=not a.quick)))
