"""The whole fleet in one process on one executor (tests and benchmarks; scripts -> nodes).

    with InProcessFleet(plan, domain_context) as fleet:
        fleet.run_until(lambda: fleet.monitor.finished, timeout=120)

Same nodes and parameters as the multi-process orchestrator (fleet_config), each in its
namespace, all in one rclpy Context and one SingleThreadedExecutor. As there, a fleet without a
key of the user's and not ``insecure`` signs with a key made for it (a file only its owner reads,
removed at teardown). Teardown destroys every node,
shuts the executor and the context down, even when the body raised.
"""
from __future__ import annotations

import os
import tempfile
import time
from typing import Callable, Optional

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor

from slip_bringup.fleet_config import FleetPlan, robot_parameters, world_parameters
from slip_bringup.monitor_node import FleetMonitor
from slip_bringup.runtime import key_environment
from slip_common.fleet_key import KEY_ENV
from slip_common.ros_util import parameter_overrides
from slip_consensus.consensus_node import ConsensusNode
from slip_controller.controller_node import ControllerNode
from slip_estimator.estimator_node import EstimatorNode
from slip_sim.simulator_node import SimulatorNode
from slip_sim.world_node import WorldNode

NODE_CLASSES = {"simulator": SimulatorNode, "controller": ControllerNode,
                "estimator": EstimatorNode, "consensus": ConsensusNode}


class InProcessFleet:
    def __init__(self, plan: FleetPlan, context: Optional[Context] = None,
                 robot_overrides: Optional[dict[str, dict]] = None,
                 world_overrides: Optional[dict] = None, monitor: bool = True) -> None:
        self.plan = plan
        self.own_context = context is None
        self.context = context or Context()
        if self.own_context:
            rclpy.init(context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.nodes: dict[tuple[int, str], object] = {}
        self.robot_overrides = robot_overrides or {}
        self.key_file: Optional[str] = None
        made = key_environment(plan.config, split=False).get(KEY_ENV)
        if made is not None:
            fd, self.key_file = tempfile.mkstemp(prefix="slip_fleet_key_")    # mode 0600
            os.write(fd, made.encode())
            os.close(fd)
        try:
            extra = ["monitor"] if monitor else None
            wp = {**world_parameters(self.plan, extra_ready=extra), **(world_overrides or {})}
            self.world = WorldNode(context=self.context, parameter_overrides=parameter_overrides(wp))
            self.executor.add_node(self.world)
            self.monitor = None
            if monitor:
                self.monitor = FleetMonitor(plan, context=self.context)
                self.executor.add_node(self.monitor)
            for robot in plan.robots:
                for kind in NODE_CLASSES:
                    self.start_node(robot, kind)
        except BaseException:
            self.close()
            raise

    def params_of(self, robot: int, kind: str) -> dict:
        params = robot_parameters(self.plan, robot)[kind]
        if self.key_file is not None and "key_file" in params:
            params["key_file"] = self.key_file
        return {**params, **self.robot_overrides.get(kind, {})}

    def start_node(self, robot: int, kind: str, **extra_params):
        """(Re)create one node of one robot, e.g. to bring a killed consensus node back."""
        params = {**self.params_of(robot, kind), **extra_params}
        node = NODE_CLASSES[kind](context=self.context, namespace=f"/robot_{robot}",
                                  parameter_overrides=parameter_overrides(params))
        self.nodes[(robot, kind)] = node
        self.executor.add_node(node)
        return node

    def kill_node(self, robot: int, kind: str) -> None:
        """Remove a node from the graph as if its process died."""
        node = self.nodes.pop((robot, kind))
        self.executor.remove_node(node)
        node.destroy_node()

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.05)

    def run_until(self, condition: Callable[[], bool], timeout: float) -> bool:
        end = time.monotonic() + timeout
        while not condition() and time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.05)
        return condition()

    @property
    def sim_time(self) -> float:
        return self.world.now_ns * 1e-9

    def close(self) -> None:
        for node in list(self.executor.get_nodes()):
            self.executor.remove_node(node)
            node.destroy_node()
        self.nodes.clear()
        self.executor.shutdown()
        if self.own_context:
            self.context.try_shutdown()
        if self.key_file is not None:
            os.unlink(self.key_file)
            self.key_file = None

    def __enter__(self) -> "InProcessFleet":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
