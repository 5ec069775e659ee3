"""State cloning's rollout numbers at two commits, compared bit for bit.

    python tests/ab_rollout_numbers.py <old-commit>
    MPCIL_CASADI_C=0 python tests/ab_rollout_numbers.py <old-commit>   # the fallbacks

For each built-in policy (NN, MPC and NN-MPC, both actions where the policy takes them, batches
of 1 to 10), a 30-step pacejka rollout from fixed start states, its state-cloning loss and the
gradients, each computed twice in one process (the second time from the caches), at the old
commit's ``mpcil`` (extracted with ``git archive``) and at this checkout's, each in a fresh
process. Printed: the path of each policy's step at both, and the arrays whose bits differ
(none for a change that is code motion). Not a test: both runs must be on the same machine and
thread counts (docs/development.md, "Reproducibility").
"""

from __future__ import annotations

import os
import subprocess
import sys
import tarfile
import tempfile
from io import BytesIO
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
CASES = (
    ("nnmpc", "delta_rate", 10),
    ("nnmpc", "delta", 6),
    ("nnmpc", "delta_rate", 1),
    ("mpc", "delta", 5),
    ("mpc", "delta_rate", 4),
    ("nn", "delta", 10),
    ("nn", "delta", 4),
)
STEPS = 30


def record(out: Path) -> None:
    """Run the cases with the ``mpcil`` on ``sys.path`` and save their numbers to ``out``."""
    import torch

    from mpcil.algos.sc import StateCloning
    from mpcil.bench.rollout import step_path
    from mpcil.config.factories import make_policy
    from mpcil.core.track import Track
    from mpcil.plants import make_plant
    from mpcil.sim import rollout

    track = Track.paper()
    plant = make_plant("pacejka", track)
    arrays: dict[str, np.ndarray] = {}
    for kind, action, batch in CASES:
        kw = {} if kind == "nn" else {"d_la": 9.72, "backend": "qp"}
        policy = make_policy(kind, track, action=action, seed=3, **kw)
        with torch.no_grad():
            if kind == "nnmpc":
                policy.learn_mpc_weights(True)
                policy.log_w_u.fill_(-0.2)
            if kind == "mpc":
                policy.theta.copy_(torch.tensor([0.3, -0.2, 0.1, -0.1]))
        rng = np.random.default_rng(4)
        obs0 = np.zeros((batch, 6))
        obs0[:, 2] = rng.uniform(0.0, 700.0, batch)
        obs0[:, 3] = rng.normal(-0.3, 0.3, batch)
        target = torch.zeros(batch, STEPS + 1, policy.nx, dtype=torch.float64)
        target[:, :, 3] = -0.2
        batch_data = {"states": target, "obs0": torch.as_tensor(obs0)}
        for rep in range(2):
            key = f"{kind}/{action}/{batch}/{rep}"
            policy.zero_grad(set_to_none=True)
            states, _ = rollout.differentiable_rollout(policy, plant, obs0, STEPS)
            loss = StateCloning(plant).loss(policy, batch_data)
            loss.backward()
            arrays[f"{key}/states"] = states.detach().numpy()
            arrays[f"{key}/loss"] = np.array(loss.item())
            for name, p in policy.named_parameters():
                if p.grad is not None:
                    arrays[f"{key}/grad/{name}"] = p.grad.numpy().copy()
        print(f"  {kind} {action} B={batch}: {step_path(policy, batch)}")
    np.savez(out, **arrays)  # type: ignore[arg-type]


def run_at(tree: Path, out: Path) -> None:
    """:func:`record` in a fresh process with ``tree``'s ``mpcil`` first on the path."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    code = f"import sys; sys.path.insert(0, {str(REPO / 'tests')!r}); "
    code += f"import ab_rollout_numbers as ab; ab.record(__import__('pathlib').Path({str(out)!r}))"
    subprocess.run([sys.executable, "-c", code], env=env, check=True, cwd=tree)


def main(old: str) -> int:
    """Compare the old commit's numbers with this checkout's; 1 if any bit differs."""
    with tempfile.TemporaryDirectory() as tmp:
        old_tree = Path(tmp, "old")
        blob = subprocess.run(
            ["git", "-C", str(REPO), "archive", old, "mpcil"], check=True, capture_output=True
        ).stdout
        with tarfile.open(fileobj=BytesIO(blob)) as tar:
            tar.extractall(old_tree, filter="data")
        print(f"at {old}:")
        run_at(old_tree, Path(tmp, "old.npz"))
        print("at this checkout:")
        run_at(REPO, Path(tmp, "new.npz"))
        a, b = np.load(Path(tmp, "old.npz")), np.load(Path(tmp, "new.npz"))
        if sorted(a.files) != sorted(b.files):
            print("different arrays:", sorted(set(a.files) ^ set(b.files)))
            return 1
        bad = [k for k in a.files if a[k].shape != b[k].shape or a[k].tobytes() != b[k].tobytes()]
        print(f"{len(a.files)} arrays compared; bit-different: {', '.join(bad) or 'none'}")
        return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "main"))
