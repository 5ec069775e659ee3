"""Speed of the compiled solvers at two commits, measured in one process (interleaved rounds).

    MPCIL_CACHE=.cache python tests/ab_compiled_solvers.py <old-commit> [rounds]

The old commit's ``mpcil`` package is extracted (``git archive``) into a temporary directory and
renamed ``mpcil_old``, so that both versions load side by side. Each round solves the same batch
of 64 with each version in alternating order, once without and once with the gradient (solve +
vjp), on one thread; the figure is the calling thread's CPU time per sample (robust to other
processes on a shared machine). Printed: the medians and the median of the per-round ratios.
Not a test: a measurement tool (docs/mpc.md, "C sources").
"""

from __future__ import annotations

import re
import subprocess
import sys
import tarfile
import tempfile
import time
from io import BytesIO
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
CONFIGS = (
    ("delta", "weights", 30.0),
    ("delta_rate", "setpoint", 30.0),
    ("delta_rate", "setpoint", 9.72),
)


def extract_old(commit: str, into: Path) -> None:
    """``mpcil`` at ``commit`` as the package ``mpcil_old`` under ``into``."""
    blob = subprocess.run(
        ["git", "-C", str(REPO), "archive", commit, "mpcil"], check=True, capture_output=True
    ).stdout
    with tarfile.open(fileobj=BytesIO(blob)) as tar:
        tar.extractall(into, filter="data")
    (into / "mpcil").rename(into / "mpcil_old")
    for path in (into / "mpcil_old").rglob("*.py"):
        text = re.sub(r"\b(from|import) mpcil\b", r"\1 mpcil_old", path.read_text())
        path.write_text(text.replace('"mpcil.mpc"', '"mpcil_old.mpc"'))


def main(commit: str, rounds: int = 101, batch: int = 64) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        extract_old(commit, Path(tmp))
        sys.path.insert(0, tmp)
        import mpcil_old.mpc.casadi_backend as old_ca
        import mpcil_old.mpc.qp_backend as old_qp
        from mpcil_old.mpc.problem import MPCProblem as OldProblem
        from mpcil_old.track import Track as OldTrack

        import mpcil.mpc.casadi_backend as new_ca
        import mpcil.mpc.qp_backend as new_qp
        from mpcil.core.track import Track
        from mpcil.mpc.problem import MPCProblem

        for action, cost, d_la in CONFIGS:
            pn = MPCProblem(Track.paper(), action, d_la, cost)
            po = OldProblem(OldTrack.paper(), action, d_la, cost)
            rng = np.random.default_rng(0)
            x0 = np.zeros((batch, pn.nx))
            x0[:, 2] = rng.uniform(0, pn.track.length, batch)
            x0[:, 3] = rng.uniform(-1.5, 1.5, batch)
            x0[:, 4] = rng.normal(0, 0.02, batch)
            th = rng.normal(0, 0.5, (batch, pn.n_theta))
            g = np.ones((batch, 1))
            for name in ("qp", "casadi"):
                if name == "qp":
                    impls = {
                        "old": old_qp.QPBackend(po, engine="c", threads=1),
                        "new": new_qp.QPBackend(pn, engine="c", threads=1),
                    }
                else:
                    impls = {
                        "old": old_ca.CasadiBackend(po, threads=1, warm_start=False),
                        "new": new_ca.CasadiBackend(pn, threads=1, warm_start=False),
                    }
                t = {(k, m): [] for k in impls for m in ("fwd", "fwd+bwd")}
                for r in range(rounds):
                    for k in ("old", "new") if r % 2 else ("new", "old"):
                        be = impls[k]
                        t0 = time.thread_time()
                        be.solve(x0, th, need_grad=False)
                        t1 = time.thread_time()
                        _, _, ctx = be.solve(x0, th)
                        be.vjp(ctx, g)
                        t2 = time.thread_time()
                        if r:  # the first round warms up
                            t[(k, "fwd")].append((t1 - t0) / batch * 1e6)
                            t[(k, "fwd+bwd")].append((t2 - t1) / batch * 1e6)
                for m in ("fwd", "fwd+bwd"):
                    old, new = np.array(t[("old", m)]), np.array(t[("new", m)])
                    print(
                        f"{name:7s} {action}/{cost}/{d_la:<5} {m:8s} old {np.median(old):6.1f} us"
                        f"  new {np.median(new):6.1f} us  new/old {np.median(new / old):.3f}",
                        flush=True,
                    )


if __name__ == "__main__":
    main(sys.argv[1], *(int(a) for a in sys.argv[2:]))
