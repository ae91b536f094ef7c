"""DDS settings every process of the lab applies before ``rclpy.init``, and which lab (ROS domain) a
command talks to.

Discovery stays on this host unless the caller says otherwise, and Fast DDS loads the profile shipped
in ``config/fastdds.xml`` (transports for camera frames, quick discovery on a loaded machine).

One lab, one domain: ``tentacle up`` takes its ``ROS_DOMAIN_ID`` from ``--domain`` or ``lab.domain``
of ``config/lab.yaml`` (a ``ROS_DOMAIN_ID`` already in the environment wins, as in ROS), holds a
machine-wide lock for that domain while it runs (:func:`claim_domain`) and writes ``runs/lab.json``
(:data:`LAB_RECORD`). A client command of the same checkout (trial, design, campaign, ...) without a
``ROS_DOMAIN_ID`` of its own reads the domain from there, else from the lab file.
"""

from __future__ import annotations

import fcntl
import json
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import yaml

from tentacle_core.config import CONFIG_DIR, RUNS_DIR

FASTDDS_PROFILE = CONFIG_DIR / "fastdds.xml"
#: where a running `tentacle up` says which domain its lab is on (read by this checkout's commands;
#: ``TENTACLE_LAB_RECORD`` moves it, as the tests do, so that their labs leave the real one's record alone)
LAB_RECORD = Path(os.environ.get("TENTACLE_LAB_RECORD") or RUNS_DIR / "lab.json")
DEFAULT_LAB_FILE = CONFIG_DIR / "lab.yaml"
#: ROS 2 domains that Fast DDS can serve on one host (ports 7400 + 250 d must stay below 65536)
MAX_DOMAIN_ID = 232


class DomainInUse(RuntimeError):
    """Another lab on this machine holds the domain; the message says which and the way out."""


def configure_environment(environ: dict[str, str] | Any = None) -> Any:
    """Set the DDS environment variables (in ``os.environ`` unless ``environ`` is given).

    Values already set by the user win: a lab that spans machines sets its own discovery range, and a
    ``ROS_DOMAIN_ID`` in the environment is never replaced. Without one, the domain is the running
    lab's of this checkout (``runs/lab.json``), else the lab file's ``lab.domain`` (if it has one).
    Returns the mapping that was updated.
    """
    env = os.environ if environ is None else environ
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    if FASTDDS_PROFILE.is_file():
        env.setdefault("FASTDDS_DEFAULT_PROFILES_FILE", str(FASTDDS_PROFILE))
    if "ROS_DOMAIN_ID" not in env:
        record = running_lab()
        domain = record.domain if record is not None else lab_file_domain()
        if domain is not None:
            env["ROS_DOMAIN_ID"] = str(domain)
    return env


def check_domain(value: Any, where: str) -> int:
    """``value`` as a ROS domain id.

    Raises:
        ValueError: not an integer in 0..232 (``where`` names the file and key or the option).
    """
    try:
        domain = int(str(value).strip())
    except ValueError:
        raise ValueError(f"{where}: a ROS domain is an integer 0..{MAX_DOMAIN_ID}, got {value!r}") from None
    if isinstance(value, bool) or not 0 <= domain <= MAX_DOMAIN_ID:
        raise ValueError(f"{where}: a ROS domain is an integer 0..{MAX_DOMAIN_ID}, got {value!r}")
    return domain


def lab_file_domain(path: Path = DEFAULT_LAB_FILE) -> int | None:
    """``lab.domain`` of the lab file (None when it has none or cannot be read; `tentacle up` says why)."""
    try:
        data = yaml.safe_load(path.read_text())
        return check_domain(data["lab"]["domain"], f"{path}: lab.domain")
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError):
        return None


# -- the running lab's record -------------------------------------------------------------------
@dataclass(frozen=True)
class LabRecord:
    """What ``runs/lab.json`` says about the lab `tentacle up` runs from this checkout."""

    domain: int
    pid: int
    started: str
    config: str

    def describe(self) -> str:
        return f"the lab on ROS domain {self.domain} (`tentacle up`, pid {self.pid}, since {self.started})"


def _lock_path(domain: int) -> Path:
    """The machine-wide lock of ``domain`` (one per user's temporary folder)."""
    return Path(tempfile.gettempdir()) / f"tentacle-lab-domain-{domain}.lock"


def domain_claimed(domain: int) -> bool:
    """Whether a lab, a test run or a benchmark of this machine holds ``domain`` now (tools choosing a
    free domain skip it; :func:`claim_unused_domain` also takes it)."""
    return _lock_held(domain) or _flock_held(_private_lock_path(domain))


def _lock_held(domain: int) -> bool:
    """Whether some process holds ``domain``'s lock now (a SIGKILLed lab's lock is released by the kernel)."""
    return _flock_held(_lock_path(domain))


def _flock_held(path: Path) -> bool:
    """Whether some process holds the lock file ``path`` now."""
    if not path.exists():  # never created: no lab ever held it (and probing creates no file)
        return False
    try:
        with open(path) as f:
            try:
                fcntl.flock(f, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            fcntl.flock(f, fcntl.LOCK_UN)
            return False
    except OSError:
        return False


# -- private domains (a test run, a benchmark): one process each, machine-wide ---------------------
#: Fast DDS ports of domain d: 7400 + 250 d ... + 249 (the shared-memory port files carry the number)
_PORT_BASE, _PORTS_PER_DOMAIN = 7400, 250


def domains_with_shm_ports(shm: Path = Path("/dev/shm")) -> set[int]:
    """Domains with Fast DDS shared-memory port files on this host (live processes', or left by killed ones)."""
    taken = set()
    if shm.is_dir():
        for f in shm.glob("fastdds_port*"):
            digits = f.name[len("fastdds_port") :].split("_")[0]
            if digits.isdigit() and int(digits) >= _PORT_BASE:
                taken.add((int(digits) - _PORT_BASE) // _PORTS_PER_DOMAIN)
    return taken


class PrivateDomain:
    """A ROS domain this process alone uses on this machine, held by a lock until :meth:`release` or exit.

    Why: test runs and benchmarks each pick a domain of their own. Picked by process id alone, two of
    them (or a third engineer's run) landed on one domain, and then every action client saw two
    servers of each name, one of them coming and going with the other run's tests: a client is ready
    only when it has matched as many request readers as reply writers, so it was not ready for a
    minute at a time. A lock per domain makes the choice exclusive; the kernel releases it when the
    holder dies, however it dies.
    """

    def __init__(self, domain: int, lock: IO[str]) -> None:
        self.domain, self._lock = domain, lock

    def release(self) -> None:
        if not self._lock.closed:
            fcntl.flock(self._lock, fcntl.LOCK_UN)
            self._lock.close()


def _private_lock_path(domain: int) -> Path:
    return Path(tempfile.gettempdir()) / f"tentacle-private-domain-{domain}.lock"


def claim_unused_domain(
    first: int = 1, last: int = 100, exclude: frozenset[int] = frozenset(), start: int | None = None
) -> PrivateDomain:
    """Hold a domain in ``first..last`` that no lab, test run or benchmark of this machine uses.

    Domains with Fast DDS shared-memory port files are skipped too (a process of another checkout, or
    ports a SIGKILLed process left behind). The search starts at ``start`` (default: by process id).

    Raises:
        RuntimeError: every domain of the range is in use (says how many and what to stop).
    """
    span = last - first + 1
    begin = (os.getpid() if start is None else start) % span
    shm_taken = domains_with_shm_ports()
    for fallback in (False, True):  # a domain with stale port files only when no clean one is left
        for k in range(span):
            domain = first + (begin + k) % span
            if domain in exclude or _lock_held(domain) or (domain in shm_taken and not fallback):
                continue
            lock = open(_private_lock_path(domain), "a+")
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                lock.close()
                continue
            return PrivateDomain(domain, lock)
    raise RuntimeError(
        f"all {span} ROS domains {first}..{last} are held by labs, test runs or benchmarks of this machine; "
        "stop some, or set ROS_DOMAIN_ID yourself"
    )


#: the private domains this process holds until it ends (see :func:`use_unused_domain`)
_HELD: list[PrivateDomain] = []


def use_unused_domain(environ: dict[str, str] | Any = None) -> int:
    """Set ``ROS_DOMAIN_ID`` (unless the environment has one) to a domain this process holds until it
    ends (:func:`claim_unused_domain`); returns the domain. For benchmarks and tools that start a lab
    of their own: one chosen from the process id alone once landed on a test run's domain."""
    env = os.environ if environ is None else environ
    if "ROS_DOMAIN_ID" not in env:
        _HELD.append(claim_unused_domain())
        env["ROS_DOMAIN_ID"] = str(_HELD[-1].domain)
    return int(env["ROS_DOMAIN_ID"])


def running_lab(record_file: Path | None = None) -> LabRecord | None:
    """The lab of this checkout, if ``runs/lab.json`` names one that still holds its domain."""
    try:
        data = json.loads((record_file or LAB_RECORD).read_text())
        record = LabRecord(int(data["domain"]), int(data["pid"]), str(data["started"]), str(data["config"]))
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return record if _lock_held(record.domain) else None


class DomainClaim:
    """A lab's hold on its domain: the machine-wide lock and this checkout's ``runs/lab.json``.

    Use as a context manager (released on exit; the kernel releases the lock of a killed process).
    """

    def __init__(self, domain: int, config: Path, record_file: Path | None = None) -> None:
        self.domain, self.config = domain, config
        self.record_file = record_file or LAB_RECORD
        self._lock: IO[str] | None = None

    def acquire(self) -> DomainClaim:
        """Take the domain.

        Raises:
            DomainInUse: another process holds it; the message names it and says how to choose another.
        """
        path = _lock_path(self.domain)
        lock = open(path, "a+")
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.seek(0)
            holder = lock.read().strip() or "a process that did not say which"
            lock.close()
            free = next((d for d in range(self.domain + 1, MAX_DOMAIN_ID + 1) if not _lock_held(d)), None)
            raise DomainInUse(
                f"ROS domain {self.domain} is already used by another lab on this machine ({holder}); its nodes "
                f"have the same names and would take this lab's goals. Stop that lab, or start this one on "
                f"another domain: `tentacle up --domain {free if free is not None else '<0..232>'}` "
                f"(or lab.domain in {self.config}); this checkout's commands find it in {self.record_file}"
            ) from None
        started = time.strftime("%Y-%m-%d %H:%M:%S")
        lock.seek(0)
        lock.truncate()
        lock.write(f"pid {os.getpid()}, started {started}, lab file {self.config}\n")
        lock.flush()
        self._lock = lock
        self.record_file.parent.mkdir(parents=True, exist_ok=True)
        self.record_file.write_text(
            json.dumps({"domain": self.domain, "pid": os.getpid(), "started": started, "config": str(self.config)})
        )
        return self

    def release(self) -> None:
        """Give the domain back and remove ``runs/lab.json`` (if it is still ours)."""
        if self._lock is None:
            return
        try:
            if json.loads(self.record_file.read_text()).get("pid") == os.getpid():
                self.record_file.unlink()
        except (OSError, ValueError, AttributeError):
            pass
        fcntl.flock(self._lock, fcntl.LOCK_UN)
        self._lock.close()
        self._lock = None

    def __enter__(self) -> DomainClaim:
        return self if self._lock is not None else self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def claim_domain(domain: int, config: Path, record_file: Path | None = None) -> DomainClaim:
    """Take ``domain`` for a lab (see :class:`DomainClaim`); raises :class:`DomainInUse`."""
    return DomainClaim(domain, config, record_file).acquire()


def lab_description(environ: dict[str, str] | Any = None) -> str:
    """Which lab a client command talks to, in words (say it once at the start of every command)."""
    env = os.environ if environ is None else environ
    domain = env.get("ROS_DOMAIN_ID", "0") or "0"
    record = running_lab()
    if record is not None and str(record.domain) == domain.strip():
        return record.describe()
    if record is not None:
        return (
            f"ROS domain {domain} (set in the environment; this checkout's lab runs on domain {record.domain}, "
            f"see {LAB_RECORD})"
        )
    return f"ROS domain {domain} (no `tentacle up` of this checkout is running; {LAB_RECORD} names none)"
