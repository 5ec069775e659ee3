"""Throw-away services on 127.0.0.1 for the tests: PostgreSQL, ``mlflow server``, a
single-node SLURM cluster (munged, slurmctld, slurmd) and a Ray cluster (a head and one worker).

Each is a context manager that starts its daemons at free ports with their state and logs in a
temp directory, waits until they answer, yields what a client needs, and stops them by their
PIDs (never by name). :class:`Daemons` keeps the logs so a failing test can print their tails.
Without the binaries the caller skips with the reason (:func:`missing`).

Run as a script, it holds a SLURM cluster for a study outside the tests (docs/tracking.md,
"A local SLURM cluster") until Ctrl-C or SIGTERM::

    python tests/_services.py slurm /tmp/mpcil-slurm --max-time 180
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

SLURM_BINARIES = ("munged", "slurmctld", "slurmd", "sbatch", "sinfo", "scontrol", "squeue")


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def missing(binaries: tuple[str, ...]) -> list[str]:
    """The binaries of ``binaries`` that are neither on PATH nor in /usr/sbin."""
    return [b for b in binaries if shutil.which(b) is None and not Path("/usr/sbin", b).is_file()]


def _binary(name: str) -> str:
    return shutil.which(name) or str(Path("/usr/sbin", name))


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def stop_pid(pid: int, sig: int = signal.SIGTERM, wait: float = 20.0) -> None:
    """Send ``sig`` to ``pid``, then SIGKILL if it is still alive after ``wait`` seconds."""
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, sig)
    deadline = time.monotonic() + wait
    while _pid_alive(pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    if _pid_alive(pid):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


class Daemons:
    """The log files of a set of daemons, for the tails a failing test prints."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.logs: dict[str, Path] = {}

    def tails(self, lines: int = 25) -> str:
        out = []
        for name, path in self.logs.items():
            try:
                text = path.read_text(errors="replace").splitlines()[-lines:]
            except OSError:
                text = ["(no log)"]
            out.append(f"--- {name} ({path}):\n" + "\n".join(text))
        return "\n".join(out)


def wait_for(check, what: str, daemons: Daemons | None, timeout: float = 60.0) -> None:
    """Poll ``check()`` until it is true; an AssertionError with the daemons' logs if not."""
    deadline = time.monotonic() + timeout
    while not check():
        if time.monotonic() > deadline:
            raise AssertionError(
                f"{what} within {timeout:.0f} s\n{daemons.tails() if daemons else ''}"
            )
        time.sleep(0.2)


# --------------------------------------------------------------------------- PostgreSQL
def pg_bin() -> Path | None:
    """The directory of ``initdb`` and ``pg_ctl``, or None."""
    found = shutil.which("pg_ctl")
    if found:
        return Path(found).resolve().parent
    for candidate in sorted(Path("/usr/lib/postgresql").glob("*/bin"), reverse=True):
        if (candidate / "pg_ctl").is_file():
            return candidate
    return None


def postgres_problem() -> str | None:
    """Why a PostgreSQL cluster cannot be started here, or None."""
    try:
        import psycopg  # noqa: F401
    except ImportError:
        return "the postgres extra (psycopg[binary]) is not installed"
    if pg_bin() is None:
        return (
            "PostgreSQL binaries (initdb, pg_ctl) not installed; on Debian: "
            "apt-get install -y postgresql"
        )
    if os.geteuid() == 0 and shutil.which("runuser") is None:
        return "running as root without runuser: cannot start PostgreSQL"
    return None


@contextlib.contextmanager
def postgres() -> Iterator[str]:
    """A PostgreSQL cluster on 127.0.0.1:<free port>; yields its URI; stopped by its PID."""
    bindir = pg_bin()
    assert bindir is not None, postgres_problem()
    base = Path(tempfile.mkdtemp(prefix="mpcil-pg-"))  # pytest's tmp is private to its user
    data = base / "pgdata"
    prefix: list[str] = []
    if os.geteuid() == 0:  # initdb refuses to run as root: use the postgres account
        prefix = ["runuser", "-u", "postgres", "--"]
        data.mkdir()
        shutil.chown(data, "postgres")
        os.chmod(base, 0o755)
    port = free_port()
    subprocess.run(
        [*prefix, str(bindir / "initdb"), "-D", str(data), "-U", "mpcil", "--auth=trust"],
        check=True,
        capture_output=True,
        timeout=120,
    )
    subprocess.run(
        [
            *prefix,
            str(bindir / "pg_ctl"),
            "-D",
            str(data),
            "-w",
            "-l",
            str(data / "server.log"),
            "-o",
            f"-p {port} -c listen_addresses=127.0.0.1 -k {data}",
            "start",
        ],
        check=True,
        capture_output=True,
        timeout=120,
    )
    pid = int((data / "postmaster.pid").read_text().split()[0])
    try:
        yield f"postgresql://mpcil@127.0.0.1:{port}/postgres"
    finally:
        stop_pid(pid, signal.SIGINT, wait=30)  # "fast shutdown" of the postmaster
        shutil.rmtree(base, ignore_errors=True)


# --------------------------------------------------------------------------- mlflow server
@contextlib.contextmanager
def mlflow_server(
    backend: str, artifacts: Path, log: Path, python: str = sys.executable
) -> Iterator[str]:
    """``mlflow server`` on 127.0.0.1:<free port> with a proxied artifact store
    (``--artifacts-destination``: clients upload through the server, ``mlflow-artifacts:``
    URIs); yields its URL; stopped by its PID.

    It runs without its job runner (``MLFLOW_SERVER_ENABLE_JOB_EXECUTION``: the GenAI scorer
    and trace-archival scheduler, a second process that mpcil's tracking never calls)."""
    port = free_port()
    cmd = [
        python,
        "-m",
        "mlflow",
        "server",
        "--backend-store-uri",
        backend,
        "--artifacts-destination",
        str(artifacts),
        "--host",
        "127.0.0.1",
        "--port",
        str(port),
        "--workers",
        "1",
    ]
    env = {**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}
    with open(log, "w") as out:
        proc = subprocess.Popen(
            cmd, stdout=out, stderr=subprocess.STDOUT, start_new_session=True, env=env
        )
    url = f"http://127.0.0.1:{port}"

    def healthy() -> bool:
        assert proc.poll() is None, log.read_text()[-3000:]
        try:
            with urllib.request.urlopen(f"{url}/health", timeout=2) as resp:
                return resp.status == 200
        except OSError:
            return False

    try:
        wait_for(healthy, "mlflow server did not come up", None, timeout=180)
        yield url
    finally:
        os.killpg(proc.pid, signal.SIGTERM)  # the server's own process group, by its PID
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(30)


# --------------------------------------------------------------------------- SLURM
def _node_resources() -> tuple[int, int]:
    """(CPUs, RealMemory in MB) of this machine as slurmd sees it (``slurmd -C``)."""
    out = subprocess.run([_binary("slurmd"), "-C"], capture_output=True, text=True, timeout=30)
    fields = dict(f.split("=", 1) for f in out.stdout.split() if "=" in f)
    cpus = int(fields.get("CPUs", os.cpu_count() or 1))
    memory = int(fields.get("RealMemory", 1024))
    return cpus, max(256, memory - 512)  # a little below: slurmd drains a node reporting less


def _read_pid(path: Path, daemons: Daemons) -> int:
    """The PID a daemon wrote to ``path`` (waiting until it has)."""

    def written() -> bool:
        try:
            return path.read_text().strip().isdigit()
        except OSError:
            return False

    wait_for(written, f"no PID in {path}", daemons, timeout=30)
    return int(path.read_text().strip())


class Slurm:
    """A running single-node SLURM cluster: ``env`` is what its clients need (``SLURM_CONF``)."""

    def __init__(self, root: Path, partition: str, daemons: Daemons) -> None:
        self.root, self.partition, self.daemons = root, partition, daemons
        self.conf = root / "slurm.conf"
        self.env = {"SLURM_CONF": str(self.conf)}

    def run(self, *args: str, timeout: float = 30) -> subprocess.CompletedProcess:
        """A SLURM client command (``sinfo``, ``scontrol``, ...) against this cluster."""
        return subprocess.run(
            list(args),
            capture_output=True,
            text=True,
            timeout=timeout,
            env={**os.environ, **self.env},
        )


@contextlib.contextmanager
def slurm_cluster(root: Path, partition: str = "debug", max_time_min: int = 60) -> Iterator[Slurm]:
    """munged, slurmctld and slurmd on 127.0.0.1 (node ``localhost`` with this machine's CPUs
    and memory, one partition), state and logs in a temp dir; stopped by their PIDs.

    ``proctrack/linuxproc`` and ``task/none``: no cgroups; no accounting database (``sacct``
    answers "accounting storage is disabled": submitit then learns that a job ended from its
    result file). The daemons run as the current user, which also runs the jobs."""
    root.mkdir(parents=True, exist_ok=True)
    daemons = Daemons(root)
    user = subprocess.run(["id", "-un"], capture_output=True, text=True).stdout.strip()
    cpus, memory = _node_resources()
    key = root / "munge.key"
    key.write_bytes(os.urandom(1024))
    key.chmod(0o600)
    for sub in ("state", "spool"):
        (root / sub).mkdir()
    ctld_port, d_port = free_port(), free_port()
    (root / "slurm.conf").write_text(
        f"""\
ClusterName=mpcil-test
SlurmctldHost=localhost(127.0.0.1)
SlurmctldPort={ctld_port}
SlurmdPort={d_port}
SlurmUser={user}
SlurmdUser={user}
AuthType=auth/munge
AuthInfo=socket={root}/munge.socket,cred_expire=10
CredType=cred/munge
StateSaveLocation={root}/state
SlurmdSpoolDir={root}/spool
SlurmctldPidFile={root}/slurmctld.pid
SlurmdPidFile={root}/slurmd.pid
SlurmctldLogFile={root}/slurmctld.log
SlurmdLogFile={root}/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
MpiDefault=none
SwitchType=switch/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerType=sched/builtin
SchedulerParameters=sched_interval=2
ReturnToService=2
JobRequeue=1
KillWait=10
MailProg=/bin/true
NodeName=localhost NodeAddr=127.0.0.1 CPUs={cpus} RealMemory={memory} State=UNKNOWN
PartitionName={partition} Nodes=localhost Default=YES MaxTime={max_time_min} State=UP
"""
    )
    daemons.logs = {n: root / f"{n}.log" for n in ("munged", "slurmctld", "slurmd")}
    pids: list[int] = []
    slurm = Slurm(root, partition, daemons)
    try:
        subprocess.run(
            [
                _binary("munged"),
                "--force",
                f"--socket={root}/munge.socket",
                f"--key-file={key}",
                f"--log-file={root}/munged.log",
                f"--pid-file={root}/munged.pid",
                f"--seed-file={root}/munged.seed",
            ],
            check=True,
            capture_output=True,
            timeout=30,
        )
        pids.append(_read_pid(root / "munged.pid", daemons))
        env = {**os.environ, **slurm.env}
        subprocess.run([_binary("slurmctld")], check=True, capture_output=True, env=env, timeout=30)
        pids.append(_read_pid(root / "slurmctld.pid", daemons))
        subprocess.run(
            [_binary("slurmd"), "-N", "localhost"],
            check=True,
            capture_output=True,
            env=env,
            timeout=30,
        )
        pids.append(_read_pid(root / "slurmd.pid", daemons))

        def idle() -> bool:
            out = slurm.run("sinfo", "-h", "-N", "-o", "%t")
            return out.returncode == 0 and out.stdout.split() == ["idle"]

        wait_for(idle, "the node did not come up idle", daemons, timeout=60)
        yield slurm
    finally:
        if len(pids) == 3:  # jobs left by a failing test: their slurmstepd would outlive slurmd
            with contextlib.suppress(Exception):
                slurm.run("scancel", f"--partition={partition}")
                wait_for(
                    lambda: not slurm.run("squeue", "-h").stdout.strip(), "jobs left", None, 30
                )
        for pid in reversed(pids):  # slurmd, slurmctld, munged
            stop_pid(pid)


# --------------------------------------------------------------------------- Ray
class RayCluster:
    """A running Ray cluster: ``address`` (``127.0.0.1:<port>``) and the Python it runs."""

    def __init__(self, address: str, python: str, daemons: Daemons) -> None:
        self.address, self.python, self.daemons = address, python, daemons
        self.env = dict(RAY_ENV)  # what a client (the launcher) needs too


RAY_ENV = {"RAY_USAGE_STATS_ENABLED": "0", "RAY_AUTH_MODE": "disabled"}
"""Loopback only: no usage report, no token (a real cluster keeps Ray's token authentication)."""


@contextlib.contextmanager
def ray_cluster(python: str, env: dict[str, str], log_dir: Path) -> Iterator[RayCluster]:
    """A Ray head and one worker node on 127.0.0.1, one CPU each, started with ``python``'s
    ``ray start --block`` in ``env`` (what the jobs inherit); stopped by their PIDs.

    Ray's session files go to a short temp dir (its unix socket paths must stay under 108
    characters); the two ``ray start`` logs to ``log_dir``."""
    ray = str(Path(python).parent / "ray")
    temp = Path(tempfile.mkdtemp(prefix="mpcil-ray-"))
    port = free_port()
    address = f"127.0.0.1:{port}"
    common = ["--block", "--num-cpus=1", "--node-ip-address=127.0.0.1", "--disable-usage-stats"]
    daemons = Daemons(log_dir)
    procs: list[subprocess.Popen] = []
    env = {**env, **RAY_ENV}

    def start(name: str, args: list[str]) -> None:
        daemons.logs[name] = log_dir / f"{name}.log"
        with open(daemons.logs[name], "w") as out:
            procs.append(
                subprocess.Popen(
                    [ray, "start", *args, *common],
                    stdout=out,
                    stderr=subprocess.STDOUT,
                    env=env,
                    start_new_session=True,
                )
            )

    def nodes() -> int:
        for p in procs:
            assert p.poll() is None, daemons.tails()
        code = (
            "import ray; ray.init(address=%r, logging_level='ERROR'); "
            "print(sum(n['Alive'] for n in ray.nodes()))" % address
        )
        out = subprocess.run(
            [python, "-c", code], capture_output=True, text=True, env=env, timeout=120
        )
        return int(out.stdout.split()[-1]) if out.returncode == 0 and out.stdout.split() else 0

    try:
        start(
            "ray-head",
            ["--head", f"--port={port}", f"--temp-dir={temp}", "--include-dashboard=false"],
        )
        wait_for(lambda: nodes() >= 1, "the Ray head did not come up", daemons, timeout=120)
        start("ray-worker", [f"--address={address}"])
        wait_for(lambda: nodes() >= 2, "the Ray worker did not join", daemons, timeout=120)
        yield RayCluster(address, python, daemons)
    finally:
        for p in reversed(procs):  # `ray start --block` stops its node's processes on SIGTERM
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
            try:
                p.wait(5)  # a throw-away cluster: a short grace, then its whole group
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(30)
        shutil.rmtree(temp, ignore_errors=True)


# --------------------------------------------------------------------------- script
def main(argv: list[str] | None = None) -> int:
    """``python tests/_services.py slurm ROOT [--partition P] [--max-time MIN]``: start the
    single-node cluster, print the ``SLURM_CONF`` its clients need, hold it until SIGINT or
    SIGTERM, then stop its daemons by their PIDs."""
    import argparse

    parser = argparse.ArgumentParser(prog="python tests/_services.py", description=main.__doc__)
    parser.add_argument("service", choices=["slurm"])
    parser.add_argument("root", type=Path, help="a new directory for its state and logs")
    parser.add_argument("--partition", default="debug")
    parser.add_argument("--max-time", type=int, default=60, help="the partition's limit (min)")
    args = parser.parse_args(argv)
    absent = missing(SLURM_BINARIES)
    if absent:
        print(f"error: SLURM not installed ({', '.join(absent)} missing)", file=sys.stderr)
        return 1
    if args.root.exists() and any(args.root.iterdir()):
        print(f"error: {args.root} is not empty; give a new directory", file=sys.stderr)
        return 1
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    with slurm_cluster(args.root.resolve(), args.partition, args.max_time) as cluster:
        print(f"export SLURM_CONF={cluster.conf}", flush=True)
        print(
            f"partition {args.partition} (MaxTime {args.max_time} min); Ctrl-C stops it", flush=True
        )
        try:
            while True:
                time.sleep(3600)
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
