"""Test-only fault injection into ``python -m mpcil.run`` subprocesses (never library code).

The sweep tests put this directory on ``PYTHONPATH`` (see ``tests/conftest.py``,
``fault_env``), so Python imports it at start-up in the launcher and in every worker process.
``MPCIL_TEST_FIT`` patches ``mpcil.algos.fit`` (the training stages) of the jobs:

- ``fail:<policy kind>[:<exception class>]``: training of that policy raises (default
  RuntimeError; e.g. ``fail:mpc:ValueError``), a runtime failure after the run exists;
- ``sleep:<seconds>``: training first sleeps, so a test can act while jobs are RUNNING;
- ``trainer-sleep:<seconds>``: the sleep happens inside Lightning's ``Trainer.fit`` (which
  catches KeyboardInterrupt itself and calls ``sys.exit(1)``);
- ``preflight-exec-sleep:<seconds>``: the launcher's preflight check first sleeps inside the
  ``exec`` of a string (as code made by dataclasses runs), before any run exists.

``MPCIL_TEST_FIT_MARK=<path>``: a file the hook creates when it starts sleeping, so a test
acts as soon as the jobs are inside the sleep instead of after a guessed delay.
``MPCIL_TEST_FIT_RELEASE=<path>``: the sleep ends as soon as this file exists (and is skipped
when it exists already), so a test holds jobs RUNNING exactly until it has acted on them.
"""

import os

_SPEC = os.environ.get("MPCIL_TEST_FIT", "")

if _SPEC:
    import builtins
    import time

    import mpcil.algos as _algos

    _real_fit = _algos.fit
    _parts = _SPEC.split(":")
    _MARK = os.environ.get("MPCIL_TEST_FIT_MARK")
    _RELEASE = os.environ.get("MPCIL_TEST_FIT_RELEASE")

    def _sleep(seconds: float) -> None:
        if _MARK:
            with open(_MARK, "a") as mark:
                mark.write(f"{os.getpid()}\n")
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if _RELEASE and os.path.exists(_RELEASE):
                return
            time.sleep(min(0.2, max(0.0, end - time.monotonic())))

    def _fit(policy, *args, **kwargs):
        if _parts[0] == "fail" and getattr(policy, "kind", None) == _parts[1]:
            exc = getattr(builtins, _parts[2]) if len(_parts) > 2 else RuntimeError
            raise exc(f"injected training failure of the {_parts[1]} policy (MPCIL_TEST_FIT)")
        if _parts[0] == "sleep":
            _sleep(float(_parts[1]))
        return _real_fit(policy, *args, **kwargs)

    _algos.fit = _fit

    if _parts[0] == "trainer-sleep":
        import lightning.pytorch as _pl

        _real_fit_impl = _pl.Trainer._fit_impl

        def _fit_impl(self, *args, **kwargs):
            _sleep(float(_parts[1]))
            return _real_fit_impl(self, *args, **kwargs)

        _pl.Trainer._fit_impl = _fit_impl

    if _parts[0] == "preflight-exec-sleep":
        import mpcil.config.preflight as _preflight

        _real_check_launcher = _preflight.check_launcher

        def _check_launcher(*args, **kwargs):
            exec("_sleep(float(_parts[1]))", {"_sleep": _sleep, "_parts": _parts})
            return _real_check_launcher(*args, **kwargs)

        _preflight.check_launcher = _check_launcher
