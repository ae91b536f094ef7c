"""`tentacle up`: start the lab's nodes as separate processes (our replacement for `ros2 launch`).

The configuration (``config/lab.yaml``) names each node's console script and parameter file. The
launcher forwards every node's output prefixed by its name, reports a node that dies at once, restarts
it when the config says so, and on Ctrl-C or SIGTERM stops all of them (SIGINT, then SIGTERM, then
SIGKILL), so that no process outlives it; a node also gets SIGTERM when the launcher dies by SIGKILL.

One lab, one domain: the lab runs on ``--domain`` or ``lab.domain`` (an environment ``ROS_DOMAIN_ID``
wins), refuses to start when another lab of this machine holds that domain, and writes
``runs/lab.json`` for the commands of this checkout (:mod:`tentacle_ros.dds`). When only the viewer's
port is taken, the lab starts without its viewer and says so once.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TextIO

import yaml

from tentacle_core.config import CONFIG_DIR

DEFAULT_LAB_FILE = CONFIG_DIR / "lab.yaml"

#: console scripts a lab may start (ours; a lab can add its own hardware nodes here)
KNOWN_EXECUTABLES = ("coil_driver_node", "tentacle_design_node", "vision_node", "sim_camera_node", "camera_node")
_NODE_KEYS = {"executable", "params_file", "restart", "node_name", "args", "max_restarts"}
_LAB_KEYS = {"nodes", "startup_timeout_s", "shutdown_timeout_s", "view", "view_params_file", "domain", "watch"}
#: the viewer bridge (`tentacle view`): started as one more process of the lab when ``view: true``
VIEWER = "viewer"
#: the launcher's announcements (std_msgs/String, JSON: {"event": "died", "node", "how", "pid"})
LAB_EVENTS = "/lab/events"
#: `tentacle view`'s exit code when it cannot serve (port taken): restarting it cannot help
VIEWER_CANNOT_SERVE = 2
DEFAULT_VIEW_PARAMS_FILE = CONFIG_DIR / "viewer.yaml"


class LabConfigError(ValueError):
    """The lab file is unreadable or wrong; the message names the file and the key."""


@dataclass(frozen=True)
class NodeSpec:
    """One node of the graph."""

    name: str  # the key in the lab file, and the ROS node name unless node_name says otherwise
    executable: str
    params_file: Path | None
    restart: bool = False
    max_restarts: int = 5
    node_name: str = ""
    args: tuple[str, ...] = ()

    @property
    def ros_name(self) -> str:
        return self.node_name or self.name

    def command(self) -> list[str]:
        exe = _find_executable(self.executable)
        cmd = [exe, *self.args, "--ros-args"]
        if self.params_file is not None:
            cmd += ["--params-file", str(self.params_file)]
        return cmd


@dataclass(frozen=True)
class LabConfig:
    path: Path
    nodes: tuple[NodeSpec, ...]
    startup_timeout_s: float = 60.0
    shutdown_timeout_s: float = 10.0
    domain: int | None = None  # lab.domain (None: the environment's or ROS's default, 0)


def _find_executable(name: str) -> str:
    """The console script in this interpreter's bin folder, else on PATH."""
    local = Path(sys.executable).parent / name
    if local.is_file():
        return str(local)
    found = shutil.which(name)
    if found is None:
        raise LabConfigError(f"executable '{name}' is not installed (run `make setup`)")
    return found


def load_lab_config(
    path: str | Path | None = None,
    only: list[str] | None = None,
    view: bool | None = None,
    view_port: int | None = None,
) -> LabConfig:
    """Read and validate a lab file.

    Args:
        path: the lab file (default ``config/lab.yaml``).
        only: start only these nodes (by key; ``viewer`` names the viewer bridge).
        view: start the viewer bridge or not (None: as the lab file says; with ``only``, when named).
        view_port: the viewer's port instead of its parameter file's.

    Raises:
        LabConfigError: unreadable or malformed YAML, an unknown key or node, a missing parameter file.
    """
    file = Path(path) if path is not None else DEFAULT_LAB_FILE
    try:
        data = yaml.safe_load(file.read_text())
    except OSError as exc:
        raise LabConfigError(f"{file}: cannot read lab file ({exc.strerror})") from exc
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark is not None else ""
        raise LabConfigError(f"{file}:{where} malformed YAML ({getattr(exc, 'problem', exc)})") from exc
    if not isinstance(data, dict) or not isinstance(data.get("lab"), dict):
        raise LabConfigError(f"{file}: missing mapping 'lab'")
    lab = data["lab"]
    unknown = set(lab) - _LAB_KEYS
    if unknown:
        raise LabConfigError(f"{file}: lab.{sorted(unknown)[0]}: unknown key (expected {sorted(_LAB_KEYS)})")
    nodes = lab.get("nodes")
    if not isinstance(nodes, dict) or not nodes:
        raise LabConfigError(f"{file}: lab.nodes: expected a mapping of node name to settings")
    root = file.resolve().parent.parent
    specs = []
    for name, settings in nodes.items():
        key = f"lab.nodes.{name}"
        if only is not None and name not in only:
            continue
        if not isinstance(settings, dict):
            raise LabConfigError(f"{file}: {key}: expected a mapping")
        bad = set(settings) - _NODE_KEYS
        if bad:
            raise LabConfigError(f"{file}: {key}.{sorted(bad)[0]}: unknown key (expected {sorted(_NODE_KEYS)})")
        exe = settings.get("executable")
        if exe not in KNOWN_EXECUTABLES:
            raise LabConfigError(
                f"{file}: {key}.executable: unknown node executable {exe!r} (expected one of {', '.join(KNOWN_EXECUTABLES)})"
            )
        params = settings.get("params_file")
        params_path = None
        if params is not None:
            params_path = Path(params) if Path(params).is_absolute() else root / params
            if not params_path.is_file():
                raise LabConfigError(f"{file}: {key}.params_file: no such file {params_path}")
            try:
                yaml.safe_load(params_path.read_text())
            except yaml.YAMLError as exc:
                raise LabConfigError(f"{params_path}: malformed YAML (named by {file}: {key}.params_file)") from exc
        args = settings.get("args", [])
        if not isinstance(args, list):
            raise LabConfigError(f"{file}: {key}.args: expected a list of strings")
        specs.append(
            NodeSpec(
                name=str(name),
                executable=exe,
                params_file=params_path,
                restart=bool(settings.get("restart", False)),
                max_restarts=int(settings.get("max_restarts", 5)),
                node_name=str(settings.get("node_name", "")),
                args=tuple(str(a) for a in args),
            )
        )
    if VIEWER in nodes:
        raise LabConfigError(f"{file}: lab.nodes.{VIEWER}: the name is the viewer bridge's (set lab.view instead)")
    want_viewer = (VIEWER in only) if only is not None else bool(lab.get("view", False))
    if want_viewer if view is None else view:
        specs.append(_viewer_spec(file, root, lab.get("view_params_file", DEFAULT_VIEW_PARAMS_FILE), view_port))
    if only is not None:
        missing = set(only) - {s.name for s in specs} - {VIEWER}
        if missing:
            raise LabConfigError(f"{file}: lab.nodes.{sorted(missing)[0]}: no such node in the lab file")
    domain = None
    if lab.get("domain") is not None:
        from tentacle_ros.dds import check_domain

        try:
            domain = check_domain(lab["domain"], f"{file}: lab.domain")
        except ValueError as exc:
            raise LabConfigError(str(exc)) from exc
    return LabConfig(
        path=file,
        nodes=tuple(specs),
        startup_timeout_s=float(lab.get("startup_timeout_s", 60.0)),
        shutdown_timeout_s=float(lab.get("shutdown_timeout_s", 10.0)),
        domain=domain,
    )


def _viewer_spec(file: Path, root: Path, params: Any, port: int | None = None) -> NodeSpec:
    """The viewer bridge as a node of the lab (``tentacle view [--port N] --ros-args --params-file ...``)."""
    path = Path(params) if Path(params).is_absolute() else root / str(params)
    if not path.is_file():
        raise LabConfigError(f"{file}: lab.view_params_file: no such file {path}")
    args = ("view",) if port is None else ("view", "--port", str(port))
    return NodeSpec(name=VIEWER, executable="tentacle", params_file=path, restart=True, max_restarts=3, args=args)


def viewer_address(spec: NodeSpec) -> tuple[str, int]:
    """Where the viewer of ``spec`` will serve: ``--port`` of its arguments, else its parameter file's."""
    from tentacle_lab.viewer import DEFAULT_HOST, DEFAULT_PORT

    params: dict[str, Any] = {}
    if spec.params_file is not None:
        data = yaml.safe_load(spec.params_file.read_text()) or {}
        params = (data.get("viewer") or {}).get("ros__parameters") or {}
    port = (
        int(spec.args[spec.args.index("--port") + 1])
        if "--port" in spec.args
        else int(params.get("port", DEFAULT_PORT))
    )
    return str(params.get("host", DEFAULT_HOST)), port


def port_taken(host: str, port: int) -> bool:
    """Whether ``host:port`` cannot be bound now (another viewer, another program); port 0 never is."""
    if port == 0:
        return False
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        try:
            probe.bind((host, port))
        except OSError:
            return True
    return False


def die_with_parent(sig: int = signal.SIGTERM, own_group: bool = True) -> Callable[[], None]:
    """A ``preexec_fn``: the child gets ``sig`` when its parent dies, even by SIGKILL (Linux prctl).

    ``own_group``: the child gets its own process group, so a terminal's Ctrl-C reaches the parent
    only, and the parent stops its children in order (the field to zero first, the recorder last).
    """
    parent = os.getpid()

    def preexec() -> None:
        try:
            libc = ctypes.CDLL("libc.so.6", use_errno=True)
            libc.prctl(1, sig)  # PR_SET_PDEATHSIG
        except OSError:
            pass
        if os.getppid() != parent:  # the parent died before prctl took effect
            os.kill(os.getpid(), sig)
        if own_group:
            os.setpgrp()

    return preexec


@dataclass
class _Running:
    spec: NodeSpec
    process: subprocess.Popen[str]
    started_at: float
    restarts: int = 0
    reported_up: bool = False
    # A killed node stays in the ROS graph until its DDS lease runs out, so a restarted node is up
    # only when more nodes of its name are visible than at its start, or the name went and came back.
    names_at_start: int = 0
    seen_absent: bool = False
    threads: list[threading.Thread] = field(default_factory=list)


class Launcher:
    """Starts, watches and stops the lab's node processes."""

    def __init__(self, config: LabConfig, out: TextIO = sys.stdout, env: dict[str, str] | None = None):
        self.config = config
        self._out = out
        self._lock = threading.Lock()
        self._running: dict[str, _Running] = {}
        self._stopping = threading.Event()
        self._env = dict(os.environ if env is None else env)
        from tentacle_ros.dds import configure_environment

        configure_environment(self._env)
        self.exit_codes: dict[str, list[int]] = {}
        #: where node deaths are announced to the lab's clients (``/lab/events``; a trial watches it)
        self.announce: Callable[[dict[str, Any]], None] = lambda _event: None

    # -- output ---------------------------------------------------------------------------------
    def say(self, text: str) -> None:
        with self._lock:
            self._out.write(f"[tentacle up] {text}\n")
            self._out.flush()

    def _forward(self, name: str, stream: TextIO) -> None:
        width = max(len(s.name) for s in self.config.nodes)
        for line in iter(stream.readline, ""):
            with self._lock:
                self._out.write(f"[{name:<{width}}] {line.rstrip()}\n")
                self._out.flush()
        stream.close()

    # -- processes ------------------------------------------------------------------------------
    def _spawn(self, spec: NodeSpec, restarts: int = 0, names_in_graph: int = 0) -> None:
        process = subprocess.Popen(
            spec.command(),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            text=True,
            bufsize=1,
            env={**self._env, "PYTHONUNBUFFERED": "1"},
            preexec_fn=die_with_parent(signal.SIGTERM),
        )
        run = _Running(spec, process, time.monotonic(), restarts, names_at_start=names_in_graph)
        thread = threading.Thread(target=self._forward, args=(spec.name, process.stdout), daemon=True)
        thread.start()
        run.threads.append(thread)
        self._running[spec.name] = run
        self.say(f"started {spec.name} (pid {process.pid}): {' '.join(spec.command())}")

    def start(self) -> None:
        for spec in self.config.nodes:
            self._spawn(spec)

    def expected(self) -> int:
        """How many nodes this lab runs."""
        return len(self.config.nodes)

    def poll(self, visible_nodes: Counter[str] | None = None) -> None:
        """Report (and restart where configured) every node that has exited since the last poll."""
        for name, run in list(self._running.items()):
            code = run.process.poll()
            if code is None or self._stopping.is_set():
                continue
            self.exit_codes.setdefault(name, []).append(code)
            how = f"signal {-code}" if code < 0 else f"exit code {code}"
            self.say(f"node {name} DIED ({how}) after {time.monotonic() - run.started_at:.1f} s")
            self.announce({"event": "died", "node": name, "how": how, "pid": run.process.pid})
            del self._running[name]
            if name == VIEWER and code == VIEWER_CANNOT_SERVE:  # its bind fails again on every retry
                self.say(
                    f"not restarting {name}: it cannot serve (its line above says why); the lab goes on without "
                    "it (`tentacle up --view-port N` moves it)"
                )
            elif run.spec.restart and run.restarts < run.spec.max_restarts:
                self.say(f"restarting {name} ({run.restarts + 1}/{run.spec.max_restarts})")
                names = 0 if visible_nodes is None else visible_nodes[run.spec.ros_name]
                self._spawn(run.spec, run.restarts + 1, names)
            elif run.spec.restart:
                self.say(f"not restarting {name}: it died {run.restarts + 1} times")

    def report_up(self, visible_nodes: Counter[str]) -> bool:
        """Print each node that has newly appeared in the ROS graph; True when all are up."""
        for run in self._running.values():
            if run.reported_up:
                continue
            count = visible_nodes[run.spec.ros_name]
            run.seen_absent = run.seen_absent or count == 0
            if count > run.names_at_start or (count > 0 and run.seen_absent):
                run.reported_up = True
                self.say(f"up: {run.spec.name} (pid {run.process.pid}, {time.monotonic() - run.started_at:.1f} s)")
        return all(r.reported_up for r in self._running.values()) and len(self._running) == self.expected()

    def all_reported_up(self) -> bool:
        return all(r.reported_up for r in self._running.values())

    def stop(self) -> None:
        """Stop every node: SIGINT (graceful: the coil ramps to zero), then SIGTERM, then SIGKILL."""
        self._stopping.set()
        runs = list(self._running.values())
        for sig, wait_s in (
            (signal.SIGINT, self.config.shutdown_timeout_s),
            (signal.SIGTERM, 3.0),
            (signal.SIGKILL, 2.0),
        ):
            alive = [r for r in runs if r.process.poll() is None]
            if not alive:
                break
            for run in alive:
                try:
                    # a node still starting has nothing to shut down gracefully, and a SIGINT during
                    # Python's start-up only prints a KeyboardInterrupt traceback
                    os.killpg(run.process.pid, signal.SIGTERM if sig == signal.SIGINT and not run.reported_up else sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait_s
            while time.monotonic() < deadline and any(r.process.poll() is None for r in alive):
                time.sleep(0.05)
            if sig != signal.SIGINT:
                names = [r.spec.name for r in alive]
                self.say(f"sent {signal.Signals(sig).name} to {', '.join(names)}")
        for run in runs:
            for thread in run.threads:
                thread.join(timeout=1.0)
        self._running.clear()
        self.say("all nodes stopped")


def lab_domain(config: LabConfig, requested: int | None = None, environ: Any = None) -> tuple[int, str]:
    """The lab's ROS domain and where it came from: the environment's ``ROS_DOMAIN_ID`` wins (as in
    ROS), then ``requested`` (``--domain``), then ``lab.domain``, then 0.

    Raises:
        LabConfigError: an environment value that is not a domain.
    """
    from tentacle_ros.dds import check_domain

    env = os.environ if environ is None else environ
    if env.get("ROS_DOMAIN_ID", "").strip():
        try:
            domain = check_domain(env["ROS_DOMAIN_ID"], "ROS_DOMAIN_ID")
        except ValueError as exc:
            raise LabConfigError(str(exc)) from exc
        overridden = requested if requested is not None else config.domain
        note = f" (it wins over domain {overridden} of --domain/lab.domain)" if overridden not in (None, domain) else ""
        return domain, f"ROS_DOMAIN_ID of the environment{note}"
    if requested is not None:
        return requested, "--domain"
    if config.domain is not None:
        return config.domain, f"lab.domain of {config.path}"
    return 0, "the ROS default (no lab.domain, no --domain)"


def _without_untakeable_viewer(config: LabConfig) -> tuple[LabConfig, str]:
    """The config without its viewer when the viewer's port is taken, and the one line that says so."""
    for spec in config.nodes:
        if spec.name == VIEWER:
            host, port = viewer_address(spec)
            if port_taken(host, port):
                rest = tuple(n for n in config.nodes if n.name != VIEWER)
                return replace(config, nodes=rest), (
                    f"viewer not started: {host}:{port} is taken (another lab's viewer?); the lab runs without "
                    f"it. `tentacle up --view-port {port + 1}` moves it, `--no-view` leaves it out"
                )
    return config, ""


def run(
    config: LabConfig,
    stop_event: threading.Event | None = None,
    on_all_up: Callable[[], None] | None = None,
    out: TextIO = sys.stdout,
    domain: int | None = None,
) -> int:
    """Run the lab until SIGINT/SIGTERM (or ``stop_event``); returns the exit code.

    ``domain`` is ``--domain`` (see :func:`lab_domain`). Exit code 1 without starting anything when
    another lab of this machine holds the domain (the reason goes to stderr and ``out``).
    """
    from tentacle_ros.dds import DomainInUse, claim_domain

    stop = stop_event or threading.Event()
    try:
        lab_domain_id, source = lab_domain(config, domain)
        claim = claim_domain(lab_domain_id, config.path)
    except (DomainInUse, LabConfigError) as exc:
        print(f"tentacle up: {exc}", file=sys.stderr)
        if out is not sys.stdout and out is not sys.stderr:
            out.write(f"[tentacle up] {exc}\n")
        return 1
    # this process's own clients (the demo's and campaign's trials) talk to this lab too
    os.environ["ROS_DOMAIN_ID"] = str(lab_domain_id)
    config, viewer_note = _without_untakeable_viewer(config)
    launcher = Launcher(config, out=out)
    launcher.say(f"lab on ROS domain {lab_domain_id} ({source}); recorded in {claim.record_file}")
    if viewer_note:
        launcher.say(viewer_note)

    def handle(signum: int, _frame: Any) -> None:
        stop.set()

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, handle)
        signal.signal(signal.SIGTERM, handle)

    graph = None
    try:
        graph = _GraphWatcher(lab_domain_id)
        launcher.announce = graph.announce
        launcher.start()
        _watch(launcher, graph, config, stop, on_all_up)
    finally:
        launcher.stop()
        if graph is not None:
            graph.close()
        claim.release()
    return 0


def _watch(
    launcher: Launcher,
    graph: _GraphWatcher,
    config: LabConfig,
    stop: threading.Event,
    on_all_up: Callable[[], None] | None,
) -> None:
    """Report nodes up, report and restart nodes that die, until ``stop``."""
    announced = False
    started = time.monotonic()
    while not stop.is_set():
        visible = graph.node_names()
        launcher.poll(visible)
        if not launcher.all_reported_up():  # at start, and again after a restart
            all_up = launcher.report_up(visible)
            if all_up and not announced:
                announced = True
                launcher.say(f"all {launcher.expected()} nodes up; Ctrl-C stops the lab")
                if on_all_up is not None:
                    on_all_up()
            elif not announced and time.monotonic() - started > config.startup_timeout_s:
                missing = [r.spec.name for r in launcher._running.values() if not r.reported_up]
                launcher.say(f"still not in the ROS graph after {config.startup_timeout_s:.0f} s: {', '.join(missing)}")
                started = float("inf")
        stop.wait(0.1)


class _GraphWatcher:
    """Reads the ROS graph (node names) with a private context, without spinning."""

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from rclpy.context import Context

        self._context = Context()
        rclpy.init(
            context=self._context, domain_id=domain_id, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO
        )
        self._node = rclpy.create_node("tentacle_launcher", context=self._context)
        from std_msgs.msg import String

        from tentacle_ros.qos import RELIABLE

        self._events = self._node.create_publisher(String, LAB_EVENTS, RELIABLE)

    def announce(self, event: dict[str, Any]) -> None:
        """Publish ``event`` (JSON) on ``/lab/events``: a trial learns at once that a node it needs died."""
        import json

        from std_msgs.msg import String

        self._events.publish(String(data=json.dumps(event)))

    def node_names(self) -> Counter[str]:
        """How many nodes of each name the graph shows (a dead one lingers until its lease ends)."""
        return Counter(name for name, _ns in self._node.get_node_names_and_namespaces())

    def close(self) -> None:
        self._node.destroy_node()
        self._context.try_shutdown()


def main(argv: list[str] | None = None) -> int:
    """Entry point of `tentacle up`."""
    import argparse

    parser = argparse.ArgumentParser(prog="tentacle up", description=__doc__.splitlines()[0])
    parser.add_argument("--config", default=str(DEFAULT_LAB_FILE), help="lab file (default config/lab.yaml)")
    parser.add_argument(
        "--only", nargs="+", metavar="NODE", help="start only these nodes ('viewer': the viewer bridge)"
    )
    parser.add_argument("--no-view", action="store_true", help="do not start the viewer bridge (lab file: view: false)")
    parser.add_argument(
        "--domain",
        type=int,
        default=None,
        help="ROS domain of this lab (default lab.domain of the lab file; an environment ROS_DOMAIN_ID wins)",
    )
    parser.add_argument("--view-port", type=int, default=None, help="the viewer's WebSocket port (default 8765)")
    args = parser.parse_args(argv)
    if args.view_port is not None and not 0 <= args.view_port <= 65535:
        parser.error("--view-port must lie in 0..65535")
    try:
        if args.domain is not None:
            from tentacle_ros.dds import check_domain

            check_domain(args.domain, "--domain")
        config = load_lab_config(
            args.config, only=args.only, view=False if args.no_view else None, view_port=args.view_port
        )
        for spec in config.nodes:
            spec.command()  # fail now, with the file and key, if an executable is missing
    except (LabConfigError, ValueError) as exc:
        print(f"tentacle up: {exc}", file=sys.stderr)
        return 2
    return run(config, domain=args.domain)
