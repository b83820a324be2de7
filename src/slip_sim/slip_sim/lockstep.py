"""The lockstep barrier of the world: which nodes a step waits for, who is dead (pure Python).

The world publishes step k's time t_k and advances to t_{k+1} only when every expected node
has finished step k. A node is named by (robot, kind), fleet-wide nodes by (-1, kind).
Finishing is signalled by the node's own data, not by a separate ack message (world_node says
which message means what), so this machine only sees "node N is done with the step at t".

- READY: before the first step every node in `ready_expected` reports READY; start() then
  begins step 0 (or starts anyway after start_timeout: the node that is missing is named).
- A node silent for step_timeout wall seconds while the step waits for it is declared dead
  and no longer waited for; any later message from it brings it back (rejoined).

Times are integer nanoseconds of sim time; wall times are seconds of a monotonic clock passed in
by the caller, so the machine is tested without sleeping.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

Node = tuple[int, str]


@dataclass
class LockstepBarrier:
    step_nodes: list[Node]                       # the nodes every step waits for
    ready_expected: set[Node]                    # the nodes that must report READY first
    step_timeout: float                          # wall s of silence before a node is dead
    ready: set[Node] = field(default_factory=set)
    dead: set[Node] = field(default_factory=set)
    done: set[Node] = field(default_factory=set)
    step_ns: int = 0
    step_wall: float = 0.0
    started: bool = False
    timeouts: int = 0                            # steps that declared someone dead

    def heard(self, who: Node) -> bool:
        """Any message from who: True when it was dead and is back (it is waited for again)."""
        if who in self.dead:
            self.dead.discard(who)
            return True
        return False

    def report_ready(self, who: Node) -> bool:
        """who reported READY; True when every expected node has (and the run may start)."""
        self.ready.add(who)
        return not self.started and self.ready_expected <= self.ready

    def missing_ready(self) -> list[Node]:
        return sorted(self.ready_expected - self.ready)

    def start(self, wall: float) -> None:
        self.started = True
        self.begin_step(0, wall)

    def begin_step(self, step_ns: int, wall: float) -> None:
        self.step_ns, self.step_wall = int(step_ns), float(wall)
        self.done = set()

    def finished_step(self, who: Node, step_ns: int) -> bool:
        """who is done with the step at step_ns; True when the current step is complete."""
        if self.started and step_ns == self.step_ns:
            self.done.add(who)
        return self.complete()

    def waiting_for(self) -> list[Node]:
        return [w for w in self.step_nodes if w not in self.done and w not in self.dead]

    def complete(self) -> bool:
        return self.started and not self.waiting_for()

    def expire(self, wall: float) -> list[Node]:
        """Declare dead whoever the step has waited for longer than step_timeout (returns them)."""
        waiting = self.waiting_for()
        if not self.started or not waiting or wall - self.step_wall <= self.step_timeout:
            return []
        self.dead.update(waiting)
        self.timeouts += 1
        return waiting


# ---- realtime: steps that ran on a late command ---------------------------------------------------
# the line a realtime simulator logs when it stops, and fleet.py reads back from its log
LATE_STEPS_LOG = "realtime: {late} of {steps} steps ran on a late command"
_LATE_STEPS = re.compile(re.escape(LATE_STEPS_LOG).replace(r"\{late\}", r"(\d+)").replace(r"\{steps\}", r"(\d+)"))


def parse_late_steps(log_text: str) -> tuple[int, int] | None:
    """(late, steps) from the last LATE_STEPS_LOG line of a simulator's log, None without one."""
    found = _LATE_STEPS.findall(log_text)
    return (int(found[-1][0]), int(found[-1][1])) if found else None

