"""Run an app's ``main()`` inside the test process, as its command line would run it.

A test that launches the same app several times pays the interpreter's start-up (torch,
Lightning, MLflow: seconds each) once, for the launch that checks the real command line as a
user runs it; its further launches call ``main()`` here. The process-wide state an app changes
is put back afterwards: ``sys.argv``, the root logger (Hydra configures it for each job), the
sweep's parent-run variable the sweep callback exports, and torch's thread count.
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Callable, Sequence

PARENT_ENV = "MPCIL_PARENT_RUN_ID"  # mpcil.app.callbacks exports the sweep's parent run id


def run_main(main: Callable[[], object], prog: str, args: Sequence[str]) -> int:
    """Call ``main()`` with ``sys.argv = [prog, *args]``; return its exit code.

    Args:
        main: the app's entry point (``mpcil.run.main``), reading ``sys.argv``.
        prog: ``argv[0]`` (the module's name, as ``python -m`` sets it).
        args: the command line after the program.

    Returns:
        0 when ``main()`` returns, else the code of the ``SystemExit`` it raised.
    """
    import torch

    root = logging.getLogger()
    saved = (list(sys.argv), list(root.handlers), root.level, os.environ.get(PARENT_ENV))
    threads = torch.get_num_threads()
    sys.argv = [prog, *args]
    try:
        main()
        return 0
    except SystemExit as exc:
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else 1)
    finally:
        sys.argv = saved[0]
        for handler in list(root.handlers):
            if handler not in saved[1]:
                root.removeHandler(handler)
                handler.close()
        for handler in saved[1]:
            if handler not in root.handlers:
                root.addHandler(handler)
        root.setLevel(saved[2])
        if saved[3] is None:
            os.environ.pop(PARENT_ENV, None)
        else:
            os.environ[PARENT_ENV] = saved[3]
        torch.set_num_threads(threads)
