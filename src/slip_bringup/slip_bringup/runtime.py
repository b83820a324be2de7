"""Process management of a fleet run (used by fleet.py, compare.py and the tests).

Starts the world, the recorder (when available and asked for) and four nodes per robot as
separate OS processes with their parameters in ROS parameter files, watches them, shows
progress, and stops everything cleanly: SIGINT to each process group, then SIGTERM, then SIGKILL.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from slip_bringup import dds_shm
from slip_bringup.fleet_config import (
    NODE_KINDS,
    default_run_dir,
    load_config,
    make_plan,
    recorder_parameters,
    robot_parameters,
    viewer_parameters,
    world_parameters,
)
from slip_bringup.part_run import WorldPartGuard, run_robots_part
from slip_bringup.parts import Part, parse_part, start_warning
from slip_bringup.ros_session import init_ros_catching_signals, release_ros
from slip_bringup.tracking_table import format_course_table, format_table
from slip_common.fleet_key import HOW_TO_MAKE, KEY_ENV, load_key, make_key
from slip_sim.lockstep import parse_late_steps

PACKAGE_OF = {"world": "slip_sim", "simulator": "slip_sim", "controller": "slip_controller",
              "estimator": "slip_estimator", "consensus": "slip_consensus", "recorder": "slip_recording",
              "viewer": "slip_view"}
STOP_GRACE = 5.0     # s after SIGINT before SIGTERM, and again before SIGKILL


def parse_overrides(items: list[str]) -> dict:
    out = {}
    for item in items:
        if "=" not in item:
            raise SystemExit(f"--set needs KEY=VALUE, got {item!r}")
        key, value = item.split("=", 1)
        out[key.strip()] = yaml.safe_load(value)
    return out


def executable(kind: str) -> Path:
    """The installed executable of a node kind: ``<prefix of its package>/lib/<package>/<kind>``
    (found through the ament index, so a plain and a symlink install both work)."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    pkg = PACKAGE_OF[kind]
    try:
        return Path(get_package_prefix(pkg)) / "lib" / pkg / kind
    except PackageNotFoundError:
        return Path("/nonexistent") / pkg / kind      # not installed: the caller's is_file() says no



def key_environment(cfg: dict, split: bool) -> dict[str, str]:
    """What the node processes need in their environment to share the fleet key.

    A key file (``key_file``) or ``$SLIP_FLEET_KEY`` of the user's: nothing to add. Neither, on one
    host: a key made for this run, handed to the nodes in their environment (never on a command
    line, in a parameter file or a log). Neither, split over hosts (``--part``): a ValueError that
    says how to make and share one, unless ``insecure``."""
    if load_key(cfg.get("key_file", "")) is not None or cfg.get("insecure"):
        return {}
    if split:
        raise ValueError(f"a fleet split over hosts (--part) needs the same fleet key on every host: "
                         f"{HOW_TO_MAKE}; or run unsigned with --insecure")
    return {KEY_ENV: make_key()}


def describe_security(cfg: dict, env: dict[str, str]) -> str:
    """One line for the start of a run: how the fleet authenticates (naming no key)."""
    if KEY_ENV in env:
        return "fleet: ring tokens, models and estimates are signed with a key made for this run"
    if cfg.get("key_file") or os.environ.get(KEY_ENV):
        source = f"key file {cfg['key_file']}" if cfg.get("key_file") else f"${KEY_ENV}"
        return f"fleet: ring tokens, models and estimates are signed with the fleet key ({source})"
    return ("fleet: INSECURE (--insecure): no fleet key; any process on this ROS domain can forge ring tokens, "
            "models and estimates")


@dataclass
class NodeProcess:
    name: str                 # e.g. "robot_0/controller"
    robot: int                # -1 for fleet-wide nodes
    kind: str
    popen: subprocess.Popen
    log_path: Path
    reported: bool = False

    def tail(self, lines: int = 15) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return "(no log)"


def process_cpu_seconds(pid: int) -> float | None:
    """utime + stime of a process (all its threads) from /proc, None when it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class CpuMeter:
    """CPU per lockstep step of every node process and of this one, between start() (the first
    clock tick) and stop() (the end, before the nodes are stopped), from /proc."""

    def __init__(self, processes: list["NodeProcess"]) -> None:
        self.processes = processes
        self.t0: dict[str, float] = {}
        self.used: dict[str, float] = {}

    def _read(self) -> dict[str, float]:
        out = {p.name: process_cpu_seconds(p.popen.pid) for p in self.processes}
        out["orchestrator"] = time.process_time()
        return {k: v for k, v in out.items() if v is not None}

    def start(self) -> None:
        self.t0 = self._read()

    def stop(self) -> None:
        now = self._read()
        self.used = {k: now[k] - self.t0[k] for k in now if k in self.t0}

    def per_step_ms(self, steps: int, robots: int) -> dict[str, float]:
        """ms of CPU per robot per step by node kind (per-robot kinds: the mean over robots;
        fleet-wide processes: their total shared over the robots), and their sum."""
        if steps <= 0 or not self.used:
            return {}
        kinds: dict[str, float] = {}
        for name, sec in self.used.items():
            kind = name.split("/", 1)[1] if "/" in name else name
            kinds[kind] = kinds.get(kind, 0.0) + sec * 1e3 / steps / robots
        kinds["total"] = sum(kinds.values())
        return {k: round(v, 3) for k, v in kinds.items()}


def write_params(path: Path, fq_name: str, params: dict) -> None:
    path.write_text(yaml.safe_dump({fq_name: {"ros__parameters": params}}, sort_keys=True))


@dataclass
class FleetRun:
    plan: object
    out: Path
    record: bool = True
    keep_going: bool = False
    progress: bool = True
    part: Part | None = None         # fleet.py --part (slip_bringup.parts); None: the whole fleet
    peer_timeout: float = 120.0      # split runs: wall s to wait for the other parts
    view: tuple[str, int] | None = None   # fleet.py --view: the viewer's (host, port); None: no viewer
    processes: list[NodeProcess] = field(default_factory=list)
    env: dict[str, str] = field(default_factory=dict)   # added to the nodes' environment (key_environment)
    shm_before: set[str] = field(default_factory=set)    # Fast DDS files before the nodes started (dds_shm)

    def __post_init__(self) -> None:
        if self.part is None:
            self.part = parse_part(None, len(self.plan.robots))

    @property
    def recording(self) -> bool:
        """The run is recorded: by the recorder here, or (a robots part) by the world's part, which
        must then be started without --no-record too (its nodes wait for the recorder's READY)."""
        return self.record and (self.recorder_available() if self.part.world else True)

    @classmethod
    def from_config(cls, config: str | None, overrides: dict, *, out: str | None, **kw) -> "FleetRun":
        cfg = load_config(config, overrides)
        plan = make_plan(cfg)
        return cls(plan, Path(out) if out else default_run_dir(cfg["strategy"]), **kw)

    # ---- start ------------------------------------------------------------------------------
    def _spawn(self, kind: str, robot: int, params: dict) -> NodeProcess:
        ns = f"/robot_{robot}" if robot >= 0 else ""
        name = f"robot_{robot}/{kind}" if robot >= 0 else kind
        fq = f"{ns}/{kind}"
        pfile = self.out / "params" / f"{name.replace('/', '_')}.yaml"
        write_params(pfile, fq, params)
        log_path = self.out / "logs" / f"{name.replace('/', '_')}.log"
        cmd = [str(executable(kind)), "--ros-args", "--params-file", str(pfile)]
        if ns:
            cmd += ["-r", f"__ns:={ns}"]
        log = open(log_path, "w")
        popen = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 start_new_session=True,
                                 env={**os.environ, **self.env, "PYTHONUNBUFFERED": "1"})
        log.close()
        proc = NodeProcess(name, robot, kind, popen, log_path)
        self.processes.append(proc)
        return proc

    def recorder_available(self) -> bool:
        return executable("recorder").is_file()

    def start(self) -> None:
        self.shm_before = dds_shm.snapshot()
        (self.out / "params").mkdir(parents=True, exist_ok=True)
        (self.out / "logs").mkdir(parents=True, exist_ok=True)
        (self.out / "fleet.yaml").write_text(yaml.safe_dump(self.plan.config, sort_keys=False))
        extra = ["monitor"]
        recording = self.recording
        if recording:
            extra.append("recorder")
        if self.part.world:
            world = world_parameters(self.plan, extra_ready=extra)
            if self.part.split:
                # the world part gives up (naming who is missing) before the world would start
                # the clock without them
                world["start_timeout"] = self.peer_timeout + 60.0
            self._spawn("world", -1, world)
        if recording and self.part.world:
            self._spawn("recorder", -1, recorder_parameters(self.plan, self.out / "bag"))
        if self.view is not None and self.part.world:
            # not among the READY nodes: the fleet never waits for the viewer
            self._spawn("viewer", -1, viewer_parameters(self.plan, *self.view))
        for robot in self.part.robots:
            params = robot_parameters(self.plan, robot)
            for kind in NODE_KINDS:
                # recorded: READY waits until the recorder has matched the node's publishers
                self._spawn(kind, robot, {**params[kind], "wait_for_recorder": recording})

    # ---- stop -------------------------------------------------------------------------------
    def stop(self) -> None:
        # The recorder first, while every publisher is still up, so it drains what is in flight
        # (e.g. the world's last "finished" event); it closes its bag within a few seconds.
        from slip_common.ros_util import SHUTDOWN_BOUND, WATCHDOG_SIGNAL

        self._stop([p for p in self.processes if p.kind == "recorder"])
        self._stop(self.processes)
        for p in self.processes:
            if p.popen.returncode == -WATCHDOG_SIGNAL:
                print(f"fleet: {p.name}'s ROS shutdown blocked; its watchdog ended it {SHUTDOWN_BOUND:g} s after "
                      f"it was told to stop (where it blocked: the stacks at the end of {p.log_path})",
                      file=sys.stderr, flush=True)

    def remove_orphan_shm(self) -> None:
        """After stop() and this process's own ROS shutdown (until then it maps the nodes' segments):
        remove the shared-memory files of nodes that ended without Fast DDS's cleanup (dds_shm)."""
        removed = dds_shm.remove_orphans(self.shm_before)
        if removed:
            print(f"fleet: removed {len(removed)} shared-memory files the ended nodes left in {dds_shm.SHM}",
                  file=sys.stderr, flush=True)

    def _stop(self, processes: list[NodeProcess]) -> None:
        alive = [p for p in processes if p.popen.poll() is None]
        signals = (signal.SIGINT, signal.SIGTERM, signal.SIGKILL)
        for i, sig in enumerate(signals):
            for p in alive:
                try:
                    os.killpg(p.popen.pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + STOP_GRACE
            while time.monotonic() < deadline and any(p.popen.poll() is None for p in alive):
                time.sleep(0.05)
            alive = [p for p in alive if p.popen.poll() is None]
            if not alive:
                break
            if i + 1 < len(signals):
                print(f"fleet: {', '.join(p.name for p in alive)} did not stop within {STOP_GRACE:g} s of "
                      f"{sig.name}; sending {signals[i + 1].name}", file=sys.stderr, flush=True)
        for p in processes:
            p.popen.wait()

    # ---- run --------------------------------------------------------------------------------
    def realtime_report(self, monitor) -> dict:
        """What a realtime run could not keep up with: the steps each simulator integrated on an
        older command than the one answering its last sensors (from the line it logs when it
        stops), and how far the controllers' tracking_status trailed /clock (the monitor)."""
        late = steps = 0
        for p in self.processes:
            if p.kind == "simulator" and p.log_path.is_file():
                found = parse_late_steps(p.log_path.read_text(errors="replace"))
                if found:
                    late += found[0]
                    steps += found[1]
        lags = monitor.status_lags if monitor is not None else []
        return {"late_steps": late, "steps": steps,
                "status_lag_mean_s": float(sum(lags) / len(lags)) if lags else float("nan"),
                "status_lag_max_s": float(max(lags)) if lags else float("nan")}

    def dead_processes(self) -> list[NodeProcess]:
        return [p for p in self.processes if p.popen.poll() is not None and not p.reported]

    def execute(self) -> int:
        if not self.part.world:
            return run_robots_part(self)
        from slip_bringup.monitor_node import FleetMonitor
        from slip_common.ros_util import make_executor

        cfg = self.plan.config
        print(f"fleet: {len(self.plan.robots)} robots, strategy {cfg['strategy']}, {cfg['laps']} laps "
              f"({self.plan.duration:.1f} s sim), seed {cfg['seed']} -> {self.out}", flush=True)
        stop_signal, previous = init_ros_catching_signals()
        monitor = FleetMonitor(self.plan)
        executor = make_executor()
        executor.add_node(monitor)
        status = 0
        interrupted = False
        wall0 = time.monotonic()
        first_clock_wall = None
        finish_wall = None
        cpu = CpuMeter(self.processes)
        clock_at_start = 0.0
        last_print = 0.0
        laps_reported = 0
        start_reported = self.part.split       # (a split run's world part says it itself)
        domain = os.environ.get("ROS_DOMAIN_ID", "0")
        print(f"fleet: ROS_DOMAIN_ID={domain} (inspect with e.g. ROS_DOMAIN_ID={domain} ros2 topic list)", flush=True)
        # Two fleets on one DDS domain would drive each other's robots: refuse to start then.
        settle = time.monotonic() + 1.5
        while time.monotonic() < settle and not stop_signal:
            executor.spin_once(timeout_sec=0.1)
        if monitor.count_publishers("/clock") > 0:
            print(f"fleet: another fleet (or a bag player) already publishes /clock on ROS_DOMAIN_ID={domain}; "
                  "stop it or run this one with another ROS_DOMAIN_ID", file=sys.stderr, flush=True)
            release_ros(executor, monitor, previous)
            return 2
        guard = None
        try:
            if self.part.split:
                guard = WorldPartGuard(self, executor)
            self.start()
            next_check = 0.0
            while not monitor.finished:
                if stop_signal:
                    raise KeyboardInterrupt
                executor.spin_once(timeout_sec=0.1)      # one message (or none within 0.1 s)
                if first_clock_wall is None and monitor.sim_time > 0:
                    first_clock_wall = time.monotonic()
                    cpu.start()
                    clock_at_start = monitor.sim_time
                if time.monotonic() < next_check:
                    continue
                # processes, laps and progress ten times a second, not once per message
                next_check = time.monotonic() + 0.1
                for p in self.dead_processes():
                    p.reported = True
                    if p.kind == "viewer":      # it serves the user, the fleet does not need it
                        print(f"\nfleet: the viewer ended (exit code {p.popen.returncode}); the run goes on "
                              f"without it; last log lines:\n{p.tail()}", file=sys.stderr, flush=True)
                        continue
                    print(f"\nfleet: node {p.name} died (exit code {p.popen.returncode}); last log lines:\n"
                          f"{p.tail()}", file=sys.stderr, flush=True)
                    if not self.keep_going or p.robot < 0:
                        status = 1
                if not start_reported:
                    start = next((e for e in monitor.events if e.get("event") == "started"), None)
                    if start is not None:
                        start_reported = True
                        if (warning := start_warning(start)) is not None:
                            print(warning, file=sys.stderr, flush=True)
                if not status and guard is not None:
                    status = guard.check()
                if status:
                    break
                if self.part.robots and not any(p.popen.poll() is None for p in self.processes if p.robot >= 0):
                    print("fleet: no robot left running", file=sys.stderr)
                    status = 1
                    break
                now = time.monotonic()
                lap_now = self.plan.trajectory.lap_at(monitor.sim_time)
                if lap_now > laps_reported + 1 and laps_reported < int(float(cfg["laps"])):
                    # a lap is complete: fold it in, write the table so far, say it
                    laps_reported += 1
                    monitor.flush()
                    monitor.errors.write(self.out, cfg["strategy"])
                    row = monitor.errors.rows()[laps_reported - 1]
                    print(f"  lap {laps_reported} done: mean xy error {row['xy_error_m']:.4f} m, "
                          f"theta error {row['theta_error_rad']:.4f} rad, "
                          f"course error {row['course_error_rad']:.4f} rad", flush=True)
                if self.progress and now - last_print > 3.0 and first_clock_wall is not None:
                    last_print = now
                    t = monitor.sim_time
                    lap = min(self.plan.trajectory.lap_at(t), int(float(cfg["laps"])))
                    rtf = t / max(now - first_clock_wall, 1e-9)
                    print(f"  t = {t:7.2f} / {self.plan.duration:.2f} s  lap {lap}/{cfg['laps']}  "
                          f"real-time factor {rtf:4.2f}  wall {now - wall0:6.1f} s", flush=True)
            finish_wall = time.monotonic()      # the run's end, before the nodes are stopped
        except KeyboardInterrupt:
            interrupted = True
            print("\nfleet: interrupted, stopping every node", file=sys.stderr, flush=True)
        finally:
            if first_clock_wall is not None:
                cpu.stop()
            if guard is not None:
                guard.close(monitor.finished and not interrupted and not status,
                            "interrupted" if interrupted else guard.reason or "a node of the world's part died")
            self.stop()
            if release_ros(executor, monitor, previous):
                self.remove_orphan_shm()
        end_wall = time.monotonic()
        wall = end_wall - wall0
        run_end = finish_wall or end_wall
        for event in monitor.events if guard is None else []:     # (a split run printed them live)
            if event.get("event") in ("dead", "rejoined"):
                print(f"fleet: world reported robot {event.get('robot')} {event.get('node')} "
                      f"{event['event']} at t = {event.get('stamp_ns', 0) * 1e-9:.2f} s", flush=True)
        if interrupted:
            return 128 + (stop_signal[0] if stop_signal else signal.SIGINT)   # 130 Ctrl-C, 143 SIGTERM
        monitor.flush()
        monitor.errors.write(self.out, cfg["strategy"])
        rows = monitor.errors.rows()
        summary = {"strategy": cfg["strategy"], "robots": len(self.plan.robots), "laps": cfg["laps"],
                   "seed": cfg["seed"], "sim_time_s": monitor.sim_time, "wall_time_s": wall,
                   "real_time_factor": monitor.sim_time / wall if wall > 0 else 0.0,
                   # from the first clock tick on: excludes process start-up and discovery
                   "running_real_time_factor": (monitor.sim_time / (run_end - first_clock_wall)
                                                if first_clock_wall else 0.0),
                   "completed": bool(monitor.finished), "exit_status": status,
                   # from the first clock tick the orchestrator saw to the end, per robot and step
                   "cpu_ms_per_robot_step": cpu.per_step_ms(
                       int(round((monitor.sim_time - clock_at_start) / float(cfg["control_period"]))),
                       len(self.plan.robots)),
                   "events": monitor.events}
        if cfg.get("realtime"):
            summary["realtime"] = self.realtime_report(monitor)
        (self.out / "run.json").write_text(json.dumps(summary, indent=2))
        print(f"\nper-lap mean tracking error ({cfg['strategy']}, mean over robots):")
        print(format_table({cfg["strategy"]: rows}))
        course = format_course_table({cfg["strategy"]: rows})
        if course:
            print(f"\nper-lap mean course error |e_theta + alpha| ({cfg['strategy']}): direction of motion vs the path")
            print(course)
        print(f"\nwall time {wall:.1f} s, sim time {monitor.sim_time:.1f} s, "
              f"real-time factor {summary['real_time_factor']:.2f}; results in {self.out}", flush=True)
        if "realtime" in summary:
            rt = summary["realtime"]
            late = (f"{rt['late_steps']} of {rt['steps']} robot steps ran on a late command" if rt["steps"]
                    else "late commands: see each robots part's output")
            print(f"realtime: {late}; tracking_status lagged /clock by {rt['status_lag_mean_s']:.3f} s on average, "
                  f"{rt['status_lag_max_s']:.3f} s at most", flush=True)
        per_kind = summary["cpu_ms_per_robot_step"]
        if per_kind:
            print("CPU per robot per step: " + ", ".join(f"{k} {v:.2f} ms" for k, v in per_kind.items()
                                                         if k != "total") + f"; total {per_kind['total']:.2f} ms")
        return status
