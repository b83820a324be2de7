"""A small `ros2` command for the Python-wheel ROS 2 install, which has no ros2cli.

Covers, with ros2cli's (Jazzy) output formats:

    ros2 topic list [-t] [-c] [-a] [-v]
    ros2 topic info TOPIC [-v]
    ros2 topic type TOPIC
    ros2 topic echo TOPIC [TYPE] [--once] [--field F] [--timeout S] [-l N | -f] [--no-arr] [--no-str]
    ros2 topic hz TOPIC [--window N] [--use-sim-time] [--timeout S]
    ros2 node list [-a] [-c]
    ros2 bag info PATH
    ros2 run PACKAGE EXECUTABLE [ARGS...]     (e.g. ros2 run slip_bringup fleet --robots 2)
    ros2 pkg list | ros2 pkg executables [PACKAGE]
    ros2 bag reindex PATH        (a bag left by a dead recorder: salvage and rebuild metadata.yaml)

It is built on rclpy's graph API and raw/typed subscriptions. There is no daemon: every call
discovers the graph itself, waiting until it has been stable for a moment (at most --spin-time
seconds, default 5). `--timeout` of `topic hz` is an addition of this tool (ros2cli runs hz until
Ctrl-C). Exit status as ros2cli: 0, 1 with a one-line reason on stderr, 2 on Ctrl-C.
On a system install (/opt/ros/jazzy) the real ros2cli is used instead; setup.sh installs this
tool as .venv/bin/ros2 only in the wheel environment.
"""
from __future__ import annotations

import argparse
import array
import importlib
import math
import os
import sys
import time
from collections import OrderedDict
from pathlib import Path
from typing import Callable, Sequence

import yaml

DEFAULT_TRUNCATE_LENGTH = 128
DEFAULT_WINDOW_SIZE = 10000
# A new participant finds the others on their periodic announcements: every 0.5 s with the
# project's Fast DDS profile (config/fastdds.xml, set by scripts/env.sh), every 3 s without it.
# The graph must stay unchanged for longer than one period to count as discovered, and the
# longest wait must exceed the 3 s default period: with the old 3 s wait `node list` printed an
# empty graph in CI.
SPIN_TIME = 5.0        # s, the longest discovery wait
STABLE_TIME = 1.0      # s the graph must stay unchanged to count as discovered


class CliError(RuntimeError):
    """A one-line reason; main() prints it on stderr and exits 1 (like ros2cli)."""


# ---- graph access -----------------------------------------------------------------------------

class GraphNode:
    """A hidden node in its own context, like ros2cli's DirectNode (no daemon)."""

    def __init__(self, spin_time: float = SPIN_TIME, use_sim_time: bool = False) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter
        from rclpy.signals import SignalHandlerOptions

        self.rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(
            f"_ros2cli_lite_{os.getpid()}", namespace="/", context=self.context,
            start_parameter_services=False,
            parameter_overrides=[Parameter("use_sim_time", value=True)] if use_sim_time else [])
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.spin_time = spin_time
        self._stable = False

    def close(self) -> None:
        try:
            self.executor.remove_node(self.node)
            self.node.destroy_node()
            self.executor.shutdown()
        finally:
            self.context.try_shutdown()

    def __enter__(self) -> "GraphNode":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _snapshot(self):
        return (tuple(sorted(self.node.get_node_names_and_namespaces())),
                tuple(sorted((n, tuple(t)) for n, t in self.node.get_topic_names_and_types())))

    def discover(self, until: Callable[[], bool] | None = None) -> bool:
        """Wait for discovery: until `until()` holds (at most spin_time), or, without `until`,
        until another node is seen and the graph has not changed for STABLE_TIME (once per
        node; an empty graph costs the whole spin_time); returns until()."""
        if until is None and self._stable:
            return True
        start = time.monotonic()
        deadline = start + self.spin_time
        last, stable_since = None, start
        while True:
            now = time.monotonic()
            if until is not None and until():
                return True
            snap = self._snapshot()
            if snap != last:
                last, stable_since = snap, now
            elif until is None and now - stable_since >= STABLE_TIME and self._sees_others(snap):
                self._stable = True
                return True
            if now >= deadline:
                self._stable = self._stable or until is None
                return until() if until is not None else True
            self.executor.spin_once(timeout_sec=0.05)

    def _sees_others(self, snap) -> bool:
        """A new participant sees only itself until discovery has run: do not call that stable."""
        return any((name, ns) != (self.node.get_name(), self.node.get_namespace()) for name, ns in snap[0])

    def spin_once(self, timeout: float = 0.1) -> None:
        self.executor.spin_once(timeout_sec=timeout)

    def topic_types(self, topic: str) -> list[str] | None:
        for name, types in self.node.get_topic_names_and_types():
            if name == topic:
                return list(types)
        return None


def is_hidden(name: str) -> bool:
    return any(token.startswith("_") for token in name.split("/") if token)


def full_name(name: str, namespace: str) -> str:
    return namespace.rstrip("/") + "/" + name


def get_message(type_name: str):
    """'pkg/msg/Name' (or 'pkg/Name') -> the message class."""
    parts = type_name.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(parts):
        raise CliError("The passed message type is invalid")
    try:
        return getattr(importlib.import_module(f"{parts[0]}.{parts[1]}"), parts[2])
    except (ImportError, AttributeError):
        raise CliError("The passed message type is invalid") from None


def choose_qos(node, topic: str):
    """ros2cli's rule: sensor-data QoS, reliable / transient local only if every publisher is."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

    qos = QoSProfile(history=qos_profile_sensor_data.history, depth=qos_profile_sensor_data.depth,
                     reliability=qos_profile_sensor_data.reliability, durability=qos_profile_sensor_data.durability)
    infos = node.get_publishers_info_by_topic(topic)
    if not infos:
        return qos
    reliable = sum(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
    latched = sum(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
    if reliable == len(infos):
        qos.reliability = ReliabilityPolicy.RELIABLE
    else:
        if reliable:
            print("Some, but not all, publishers are offering QoSReliabilityPolicy.RELIABLE. Falling back to "
                  "QoSReliabilityPolicy.BEST_EFFORT as it will connect to all publishers")
        qos.reliability = ReliabilityPolicy.BEST_EFFORT
    if latched == len(infos):
        qos.durability = DurabilityPolicy.TRANSIENT_LOCAL
    else:
        if latched:
            print("Some, but not all, publishers are offering QoSDurabilityPolicy.TRANSIENT_LOCAL. Falling back "
                  "to QoSDurabilityPolicy.VOLATILE as it will connect to all publishers")
        qos.durability = DurabilityPolicy.VOLATILE
    return qos


# ---- message -> YAML (rosidl_runtime_py.convert's format) --------------------------------------

def _represent_ordereddict(dumper, data):
    return dumper.represent_mapping("tag:yaml.org,2002:map", data.items())


class _Dumper(yaml.SafeDumper):
    pass


_Dumper.add_representer(OrderedDict, _represent_ordereddict)


def _type_name(value_type) -> str:
    from rosidl_parser import definition as d
    if isinstance(value_type, d.BasicType):
        return value_type.typename
    if isinstance(value_type, d.AbstractString):
        return "string"
    if isinstance(value_type, d.AbstractWString):
        return "wstring"
    if isinstance(value_type, d.NamedType):
        return value_type.name
    if isinstance(value_type, d.NamespacedType):
        return "/".join(value_type.namespaced_name())
    return "unknown"


def _abbreviate_array(value, field_type) -> str:
    from rosidl_parser import definition as d
    name = _type_name(field_type.value_type)
    if isinstance(field_type, d.Array):
        return f"<array type: {name}[{field_type.size}]>"
    if isinstance(field_type, d.BoundedSequence):
        return f"<sequence type: {name}[{field_type.maximum_size}], length: {len(value)}>"
    if isinstance(field_type, d.UnboundedSequence):
        return f"<sequence type: {name}, length: {len(value)}>"
    return "unknown"


def _convert(value, field_type=None, truncate_length=None, no_arr=False, no_str=False):
    import numpy
    if isinstance(value, bytes):
        if truncate_length is not None and len(value) > truncate_length:
            return "".join(chr(c) for c in value[:truncate_length]) + "..."
        return "".join(chr(c) for c in value)
    if isinstance(value, str):
        if no_str:
            return f"<string length: <{len(value)}>>"
        if truncate_length is not None and len(value) > truncate_length:
            return value[:truncate_length] + "..."
        return value
    if isinstance(value, (list, tuple, array.array, numpy.ndarray)):
        kind = tuple if isinstance(value, tuple) else list
        if no_arr and field_type is not None:
            return _abbreviate_array(value, field_type)
        items = list(value)
        tail = []
        if truncate_length is not None and len(items) > truncate_length:
            items, tail = items[:truncate_length], ["..."]
        return kind([_convert(v, None, truncate_length, no_arr, no_str) for v in items] + tail)
    if isinstance(value, numpy.number):
        return value.item()
    if isinstance(value, (bool, float, int)):
        return value
    return message_to_ordereddict(value, truncate_length=truncate_length, no_arr=no_arr, no_str=no_str)


def message_to_ordereddict(msg, *, truncate_length=None, no_arr=False, no_str=False) -> OrderedDict:
    out = OrderedDict()
    for name, field_type in zip(msg.get_fields_and_field_types().keys(), msg.SLOT_TYPES):
        out[name] = _convert(getattr(msg, name, None), field_type, truncate_length, no_arr, no_str)
    return out


def message_to_yaml(msg, *, truncate_length=None, no_arr=False, no_str=False, flow_style=False) -> str:
    return yaml.dump(message_to_ordereddict(msg, truncate_length=truncate_length, no_arr=no_arr, no_str=no_str),
                     Dumper=_Dumper, allow_unicode=True, width=sys.maxsize, default_flow_style=flow_style)


# ---- verbs -------------------------------------------------------------------------------------

def topic_list(args) -> int:
    with GraphNode(args.spin_time) as g:
        g.discover()
        topics = sorted((n, t) for n, t in g.node.get_topic_names_and_types()
                        if args.include_hidden_topics or not is_hidden(n))
        if args.count_topics:
            print(len(topics))
            return 0
        if args.verbose:
            for publishers in (True, False):
                text = ("Published" if publishers else "Subscribed") + " topics:\n"
                for name, types in topics:
                    n = g.node.count_publishers(name) if publishers else g.node.count_subscribers(name)
                    if n:
                        word = "publisher" if publishers else "subscriber"
                        text += f" * {name} [{', '.join(types)}] {n} {word}{'s' if n > 1 else ''}\n"
                print(text)
            return 0
        for name, types in topics:
            print(f"{name} [{', '.join(types)}]" if args.show_types else name)
    return 0


def _need_topic(g: GraphNode, topic: str) -> list[str] | None:
    g.discover(until=lambda: g.topic_types(topic) is not None)
    return g.topic_types(topic)


def topic_info(args) -> int | str:
    with GraphNode(args.spin_time) as g:
        types = _need_topic(g, args.topic_name)
        if types is None:
            return f"Unknown topic '{args.topic_name}'"
        g.discover()                               # every endpoint, not just the first one seen
        end = "\n\n" if args.verbose else "\n"
        print(f"Type: {types[0] if len(types) == 1 else types}", end=end)
        print(f"Publisher count: {g.node.count_publishers(args.topic_name)}", end=end)
        if args.verbose:
            for info in g.node.get_publishers_info_by_topic(args.topic_name):
                print(info, end=end)
        print(f"Subscription count: {g.node.count_subscribers(args.topic_name)}", end=end)
        if args.verbose:
            for info in g.node.get_subscriptions_info_by_topic(args.topic_name):
                print(info, end=end)
    return 0


def topic_type(args) -> int | str:
    with GraphNode(args.spin_time) as g:
        types = _need_topic(g, args.topic_name)
        if types is None:
            return "Unknown topic"
        for t in types:
            print(t)
    return 0


def topic_echo(args) -> int | str:
    fields = None
    if args.field is not None:
        fields = [f for f in args.field.split(".") if f]
        if not fields:
            return f"Invalid field value '{args.field}'"
    truncate = None if args.full_length else args.truncate_length
    with GraphNode(args.spin_time) as g:
        if args.message_type is None:
            types = _need_topic(g, args.topic_name)
            if types is None:
                return "Could not determine the type for the passed topic"
            if len(types) > 1:
                return f"Cannot echo topic '{args.topic_name}', as it contains more than one type: [{', '.join(types)}]"
            msg_class = get_message(types[0])
        else:
            msg_class = get_message(args.message_type)
            _need_topic(g, args.topic_name)
        g.discover(until=lambda: g.node.count_publishers(args.topic_name) > 0)
        state = {"done": False, "error": None}

        def on_msg(msg) -> None:
            if state["done"]:
                return
            sub = msg
            for f in fields or ():
                try:
                    sub = getattr(sub, f)
                except AttributeError as exc:
                    state["error"], state["done"] = f"Invalid field '{'.'.join(fields)}': {exc}", True
                    return
            if args.once:
                state["done"] = True
            if not hasattr(sub, "__slots__"):
                print(sub, end="\n---\n", flush=True)
            else:
                print(message_to_yaml(sub, truncate_length=truncate, no_arr=args.no_arr, no_str=args.no_str,
                                      flow_style=args.flow_style), end="---\n", flush=True)

        g.node.create_subscription(msg_class, args.topic_name, on_msg, choose_qos(g.node, args.topic_name))
        deadline = time.monotonic() + args.timeout if args.timeout else math.inf
        while not state["done"] and time.monotonic() < deadline:
            g.spin_once(0.1)
        if state["error"]:
            return state["error"]
    return 0


class TopicHz:
    """ros2cli's ROSTopicHz for one topic: intervals between receptions, printed once a second."""

    def __init__(self, clock, window_size: int) -> None:
        self.clock, self.window_size = clock, window_size
        self.msg_t0, self.msg_tn, self.last_printed_tn = -1, 0, 0
        self.times: list[int] = []

    def callback(self, _msg) -> None:
        now = self.clock.now().nanoseconds
        if now == 0:                                   # sim time not started, or reset
            if self.times:
                print("time has reset, resetting counters")
                self.times = []
            return
        if self.msg_t0 < 0 or self.msg_t0 > now:
            self.msg_t0 = self.msg_tn = now
            self.times = []
        else:
            self.times.append(now - self.msg_tn)
            self.msg_tn = now
        if len(self.times) > self.window_size:
            self.times.pop(0)

    def get_hz(self):
        if not self.times:
            return None
        if self.last_printed_tn == 0:
            self.last_printed_tn = self.msg_tn
            return None
        if self.msg_tn < self.last_printed_tn + 1e9:
            return None
        n = len(self.times)
        mean = sum(self.times) / n
        rate = 1.0 / mean if mean > 0 else 0.0
        std_dev = math.sqrt(sum((x - mean) ** 2 for x in self.times) / n)
        self.last_printed_tn = self.msg_tn
        return rate, min(self.times), max(self.times), std_dev, n

    def print_hz(self) -> None:
        ret = self.get_hz()
        if ret is None:
            return
        rate, min_delta, max_delta, std_dev, window = ret
        print("average rate: %.3f\n\tmin: %.3fs max: %.3fs std dev: %.5fs window: %s"
              % (rate * 1e9, min_delta * 1e-9, max_delta * 1e-9, std_dev * 1e-9, window), flush=True)


def topic_hz(args) -> int | str:
    with GraphNode(args.spin_time, use_sim_time=args.use_sim_time) as g:
        # hz waits for the topic to appear (for ever, as ros2cli; with --timeout at most
        # --spin-time), then measures for --timeout seconds: a slow discovery does not eat the
        # measurement
        give_up = time.monotonic() + args.spin_time if args.timeout else math.inf
        types = None
        while types is None and time.monotonic() < give_up:
            types = _need_topic(g, args.topic_name)
        if types is None:
            return 0
        deadline = time.monotonic() + args.timeout if args.timeout else math.inf
        msg_class = get_message(types[0])
        hz = TopicHz(g.node.get_clock(), args.window_size)
        g.node.create_subscription(msg_class, args.topic_name, hz.callback,
                                   choose_qos(g.node, args.topic_name), raw=True)
        while time.monotonic() < deadline:
            g.spin_once(0.05)
            hz.print_hz()
    return 0


def node_list(args) -> int:
    with GraphNode(args.spin_time) as g:
        g.discover()
        names = [full_name(n, ns) for n, ns in g.node.get_node_names_and_namespaces()]
        own = g.node.get_fully_qualified_name()
        names = sorted(n for n in names if n != own and (args.all or not is_hidden(n)))
        if args.count_nodes:
            print(len(names))
            return 0
        if len(names) != len(set(names)):
            print("WARNING: Be aware that there are nodes in the graph that share an exact name, "
                  "which can have unintended side effects.", file=sys.stderr)
        for n in names:
            print(n)
    return 0


def _format_size(size: int) -> str:
    value, units, i = float(size), ["B", "KiB", "MiB", "GiB", "TiB"], 0
    while value >= 1024 and i < 4:
        value /= 1024
        i += 1
    return f"{value:.{0 if i == 0 else 1}f} {units[i]}"


def _format_seconds(ns: int) -> str:
    return f"{ns // 1_000_000_000}.{ns % 1_000_000_000:09d}"


def _format_time_point(ns: int) -> str:
    t = time.localtime(ns // 1_000_000_000)
    day = time.strftime("%d", t).lstrip("0").rjust(2)              # %e: space-padded day
    return (f"{time.strftime('%b', t)} {day} {time.strftime('%Y %H:%M:%S', t)}.{ns % 1_000_000_000:09d} "
            f"({_format_seconds(ns)})")


def format_bag_info(path: Path) -> str:
    """`ros2 bag info` (rosbag2_py format_bag_meta_data) from metadata.yaml."""
    meta_path = path / "metadata.yaml" if path.is_dir() else path
    if not meta_path.is_file():
        raise CliError(f"[ERROR] [ros2bag]: Could not read metadata for {path}: no metadata.yaml "
                       "(a bag whose recorder died before writing it: try 'ros2 bag reindex')")
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    info = yaml.load(meta_path.read_text(), Loader=loader)["rosbag2_bagfile_information"]
    bag_dir = meta_path.parent
    size = sum(p.stat().st_size for p in bag_dir.rglob("*") if p.is_file())
    start = int(info["starting_time"]["nanoseconds_since_epoch"])
    duration = int(info["duration"]["nanoseconds"])
    pad = " " * 19
    files = info.get("relative_file_paths") or []
    topics = sorted(info.get("topics_with_message_count") or [], key=lambda t: t["topic_metadata"]["name"])
    lines = ["", "Files:             " + (files[0] if files else "")]
    lines += [pad + f for f in files[1:]]
    lines += [f"Bag size:          {_format_size(size)}",
              f"Storage id:        {info.get('storage_identifier', '')}",
              f"ROS Distro:        {info.get('ros_distro') or 'unknown'}",
              f"Duration:          {_format_seconds(duration)}s",
              f"Start:             {_format_time_point(start)}",
              f"End:               {_format_time_point(start + duration)}",
              f"Messages:          {info.get('message_count', 0)}"]
    rows = [f"Topic: {t['topic_metadata']['name']} | Type: {t['topic_metadata']['type']} | "
            f"Count: {t['message_count']} | Serialization Format: {t['topic_metadata']['serialization_format']}"
            for t in topics]
    lines.append("Topic information: " + (rows[0] if rows else ""))
    lines += [pad + r for r in rows[1:]]
    lines += ["Service:           0", "Service information: "]
    state = (info.get("custom_data") or {}).get("slip.state")
    if state == "recording":
        print(f"warning: {bag_dir} was not closed: its recorder is still running, or died (then "
              f"'ros2 bag reindex {bag_dir}' recovers the unfinished file)", file=sys.stderr)
    return "\n".join(lines)


def bag_info(args) -> int | str:
    print(format_bag_info(Path(args.bag_path)))
    return 0


def bag_reindex(args) -> int | str:
    try:
        from slip_recording.recovery import recover
    except ImportError:
        return "ros2 bag reindex needs the workspace (source scripts/env.sh)"
    try:
        report = recover(Path(args.bag_path))
    except ValueError as exc:
        return str(exc)
    for name, kept in report.recovered.items():
        print(f"recovered {name}: {kept} messages")
    print(f"{args.bag_path}: {len(report.files)} file(s), {report.message_count} messages; metadata.yaml rebuilt")
    return 0


# ---- command line ------------------------------------------------------------------------------

def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError("value must be non-negative integer")
    return value


def _positive_int(text: str) -> int:
    value = int(text)
    if value <= 0:
        raise argparse.ArgumentTypeError("value must be a positive integer")
    return value


def _executables(package: str) -> list[str]:
    """The executables a package installs into <prefix>/lib/<package> (where ros2cli looks)."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix
    try:
        libdir = Path(get_package_prefix(package)) / "lib" / package
    except PackageNotFoundError:
        raise CliError("Package not found") from None
    return sorted(p.name for p in libdir.iterdir() if p.is_file() and os.access(p, os.X_OK)) \
        if libdir.is_dir() else []


def run(args) -> int | str:
    if args.executable_name not in _executables(args.package_name):
        raise CliError("No executable found")
    from ament_index_python.packages import get_package_prefix
    exe = Path(get_package_prefix(args.package_name)) / "lib" / args.package_name / args.executable_name
    argv = list(args.argv)
    if argv[:1] == ["--"]:
        argv = argv[1:]
    os.execv(str(exe), [str(exe), *argv])     # as ros2cli: the executable replaces this process


def pkg_list(args) -> int:
    from ament_index_python.packages import get_packages_with_prefixes
    for name in sorted(get_packages_with_prefixes()):
        print(name)
    return 0


def pkg_executables(args) -> int:
    from ament_index_python.packages import get_packages_with_prefixes
    packages = [args.package_name] if args.package_name else sorted(get_packages_with_prefixes())
    for package in packages:
        for exe in _executables(package):
            print(f"{package} {exe}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="ros2", description="ros2 (lite): topic, node and bag verbs for "
                                 "the wheel install; see tools/ros2/ros2_lite.py")
    cmds = ap.add_subparsers(dest="command", metavar="Call `ros2 <command> -h` for more detailed usage.")
    cmds.required = True

    def graph_args(p):
        p.add_argument("--spin-time", type=float, default=SPIN_TIME,
                       help=f"Longest wait in seconds for discovery (default: {SPIN_TIME})")
        p.add_argument("--no-daemon", action="store_true", help="Accepted for compatibility (there is no daemon)")

    topic = cmds.add_parser("topic", help="Various topic related sub-commands")
    verbs = topic.add_subparsers(dest="verb", metavar="Call `ros2 topic <command> -h` for more detailed usage.")
    verbs.required = True
    p = verbs.add_parser("list", help="Output a list of available topics")
    graph_args(p)
    p.add_argument("-t", "--show-types", action="store_true", help="Additionally show the topic type")
    p.add_argument("-c", "--count-topics", action="store_true", help="Only display the number of topics discovered")
    p.add_argument("-a", "--all", "--include-hidden-topics", dest="include_hidden_topics", action="store_true",
                   help="Consider hidden topics as well")
    p.add_argument("-v", "--verbose", action="store_true", help="List full details about each topic")
    p.set_defaults(func=topic_list)
    p = verbs.add_parser("info", help="Print information about a topic")
    graph_args(p)
    p.add_argument("topic_name", help="Name of the ROS topic to get info (e.g. '/chatter')")
    p.add_argument("-v", "--verbose", action="store_true",
                   help="Prints detailed information like the node name, node namespace, topic type, "
                        "topic type hash, GUID, and QoS Profile of the publishers and subscribers to this topic")
    p.set_defaults(func=topic_info)
    p = verbs.add_parser("type", help="Print a topic's type")
    graph_args(p)
    p.add_argument("topic_name", help="Name of the ROS topic to get type (e.g. '/chatter')")
    p.set_defaults(func=topic_type)
    p = verbs.add_parser("echo", help="Output messages from a topic")
    graph_args(p)
    p.add_argument("topic_name", help="Name of the ROS topic to listen to (e.g. '/chatter')")
    p.add_argument("message_type", nargs="?", help="Type of the ROS message (e.g. 'std_msgs/msg/String')")
    p.add_argument("--field", default=None, help="Echo a selected field of a message. Use '.' to select sub-fields.")
    p.add_argument("--full-length", "-f", action="store_true", help="Output all elements for arrays, bytes and strings")
    p.add_argument("--truncate-length", "-l", type=_non_negative_int, default=DEFAULT_TRUNCATE_LENGTH,
                   help=f"The length to truncate arrays, bytes, and string to (default: {DEFAULT_TRUNCATE_LENGTH})")
    p.add_argument("--no-arr", action="store_true", help="Don't print array fields of messages")
    p.add_argument("--no-str", action="store_true", help="Don't print string fields of messages")
    p.add_argument("--flow-style", action="store_true", help="Print collections in the block style")
    p.add_argument("--once", action="store_true", help="Print the first message received and then exit.")
    p.add_argument("--timeout", type=float, default=None, metavar="N", help="Set a timeout in seconds for waiting")
    p.set_defaults(func=topic_echo)
    p = verbs.add_parser("hz", help="Print the average receiving rate to screen")
    graph_args(p)
    p.add_argument("topic_name", help="Name of the ROS topic to listen to (e.g. '/chatter')")
    p.add_argument("--window", "-w", dest="window_size", type=_positive_int, default=DEFAULT_WINDOW_SIZE,
                   help=f"window size, in # of messages, for calculating rate (default: {DEFAULT_WINDOW_SIZE})")
    p.add_argument("--use-sim-time", action="store_true", help="Measure in the /clock time of the graph")
    p.add_argument("--timeout", type=float, default=None, metavar="N",
                   help="Measure for N seconds once the topic is found, then stop (this tool only; "
                        "ros2cli runs until Ctrl-C)")
    p.set_defaults(func=topic_hz)

    node = cmds.add_parser("node", help="Various node related sub-commands")
    verbs = node.add_subparsers(dest="verb", metavar="Call `ros2 node <command> -h` for more detailed usage.")
    verbs.required = True
    p = verbs.add_parser("list", help="Output a list of available nodes")
    graph_args(p)
    p.add_argument("-a", "--all", action="store_true", help="Display all nodes even hidden ones")
    p.add_argument("-c", "--count-nodes", action="store_true", help="Only display the number of nodes discovered")
    p.set_defaults(func=node_list)

    p = cmds.add_parser("run", help="Run a package specific executable")
    p.add_argument("package_name", help="Name of the ROS package")
    p.add_argument("executable_name", help="Name of the executable")
    p.add_argument("argv", nargs=argparse.REMAINDER, help="Pass arbitrary arguments to the executable")
    p.set_defaults(func=run)

    pkg = cmds.add_parser("pkg", help="Various package related sub-commands")
    verbs = pkg.add_subparsers(dest="verb", metavar="Call `ros2 pkg <command> -h` for more detailed usage.")
    verbs.required = True
    p = verbs.add_parser("list", help="Output a list of available packages")
    p.set_defaults(func=pkg_list)
    p = verbs.add_parser("executables", help="Output a list of package specific executables")
    p.add_argument("package_name", nargs="?", help="Name of the ROS package")
    p.set_defaults(func=pkg_executables)

    bag = cmds.add_parser("bag", help="Various rosbag related sub-commands")
    verbs = bag.add_subparsers(dest="verb", metavar="Call `ros2 bag <command> -h` for more detailed usage.")
    verbs.required = True
    p = verbs.add_parser("info", help="Print information about a bag to the screen")
    p.add_argument("bag_path", help="Bag to open")
    p.set_defaults(func=bag_info)
    p = verbs.add_parser("reindex", help="Reconstruct metadata file for a bag (and salvage unfinished files)")
    p.add_argument("bag_path", help="Bag to reindex")
    p.set_defaults(func=bag_reindex)
    return ap


def main(argv: Sequence[str] | None = None) -> int | str:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        return 2                      # ros2cli returns signal.SIGINT
    except (CliError, ValueError, RuntimeError) as exc:
        return str(exc)


if __name__ == "__main__":
    sys.exit(main())
