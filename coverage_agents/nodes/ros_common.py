"""Small helpers shared by the nodes: topic names, QoS, time, message <-> state conversion."""

from __future__ import annotations

import signal
import sys
from typing import Any

from builtin_interfaces.msg import Time
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from coverage_agents.messages.ros_math import robot_name as robot_name  # re-exported for the nodes
from coverage_agents.messages.ros_math import split_seconds

# A message type's first use imports rosidl_generator_py, whose __init__ also imports the
# message code generator (rosidl_parser, lark) and goes on without it on an ImportError. No
# node generates code, and the generator costs 7 MB of every process (68.0 -> 61.1 MB peak,
# a node with one publisher); a None entry makes its import raise ModuleNotFoundError.
sys.modules.setdefault('rosidl_generator_py.generate_py_impl', None)  # type: ignore[arg-type]

AGENT_STATES_TOPIC = '/coverage/agent_states'
CLOCK_TOPIC = '/clock'
STATUS_TOPIC = '/coverage/status'
MARKERS_TOPIC = '/coverage/markers'
SCENARIO_TOPIC = '/coverage/scenario'
SIM_STATUS_TOPIC = '/coverage/sim_status'
DENSITY_TOPIC = '/coverage/density'
#: The driver's tags of every robot's odometry of a tick (coverage_msgs/Tags).
ODOMETRY_TAGS_TOPIC = '/coverage/odometry_tags'
#: The recorder says it has discovered every publisher it records (latched std_msgs/String).
RECORDER_READY_TOPIC = '/coverage/recorder_ready'
#: Wall seconds a new participant takes to have learnt of every other one: they announce
#: themselves every 3 s (Fast DDS' default period), and half a period more for a loaded
#: machine. A node that decides by what the graph does not show (no other simulator, no
#: /clock) looks at least this long.
DISCOVERY_PERIOD = 3.5
#: Wall seconds one spin_once of a node's loop waits at most for an event.
SPIN_TIMEOUT = 0.5
#: Wall seconds a node that ends by itself waits for its readers to acknowledge its last data.
FLUSH_TIMEOUT = 3.0
#: Wall seconds a node process may take to end after a SIGINT or SIGTERM (its loop's end,
#: on_exit, the executor's shutdown and the nodes' farewells; it then ends without
#: destroying its entities, see run_node), or to destroy its nodes and shut rclpy down once
#: its data is safe when it ends by itself (SELF_END_GRACE). Past it the process prints every
#: thread's stack (a hang in rclpy or Fast DDS, which was seen under a flood of samples:
#: destroy_node waiting in native code with the GIL held, where no Python-level timer could
#: run) and exits with EXIT_HUNG: never unbounded, and before the runner's kill (10 s).
SHUTDOWN_GRACE = 5.0
#: The same for a process that ends by itself (the simulator after its last tick).
SELF_END_GRACE = 15.0
#: Exit code of a node process whose shutdown outlasted its grace (faulthandler's).
EXIT_HUNG = 1

#: The signal on which a node writes the stack of each of its threads to its log and goes on.
DUMP_SIGNAL = signal.SIGUSR1

#: Writer history [messages] of every stream: how far a reader (the recorder on a loaded
#: machine) may fall behind before a reliable KEEP_LAST writer overwrites what it has not
#: delivered yet: 10 s at 20 Hz. (A depth of 1 lost sim_status and states in the recorder.)
STREAM_DEPTH = 200

#: Wall seconds the first tick may wait, beyond the usual timeouts, for states and commands:
#: the simulator starts once the graph shows every endpoint, but a pair of agents may still be
#: matching their readers and writers (seconds on a loaded machine). The agent states are
#: transient local, so a late match delays the first states and loses none; a lockstep run
#: that gave up on them after neighbour_timeout would no longer be deterministic.
FIRST_TICK_TIMEOUT = 10.0

#: Commands, odometry, status: every message matters in lockstep and in the bag.
RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=STREAM_DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
#: Agent states and the simulator's status: a late joiner (a restarted agent) gets the
#: latest at once; every one reaches the recorder.
STREAM_LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=STREAM_DEPTH,
                            reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: A single value that late joiners need (the recorder's readiness).
LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: /coverage/density: the writer keeps the newest density for late joiners (a restarted
#: agent); readers keep a few, should densities come faster than they are taken.
DENSITY_QOS = LATCHED
DENSITY_READER = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                            reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: A reader of /clock as rclpy's own TimeSource has it: only the newest matters.
CLOCK_READER = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
#: For nodes that read /clock raw themselves (the agents): with use_sim_time, rclpy's
#: TimeSource would also receive every /clock and build a message object of it (a tenth of
#: an agent's Python time per tick at N = 20) for a ROS clock the node does not use.
NO_SIM_TIME = Parameter('use_sim_time', value=False)
#: A reader of every state (the recorder, a lockstep agent): reliable, and a late joiner
#: (a restarted agent) gets each robot's latest at once. Deep enough for a tick of 1000 robots.
STATES_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: A reader that needs only the newest state (or status) of each robot (a real-time agent,
#: the visualizer): best effort, as sensor data. A lost state is replaced by the robot's next one
#: a period later (its age is checked against the staleness bound), where a repair would come
#: late anyway; and no reader acknowledges: with reliable readers, each state a robot sends
#: made every other agent answer with an ACKNACK, which its writer then processed (at N = 20
#: in real time: 7-20 % of the agents' CPU, 70 % of their Fast DDS event threads' work).
NEWEST_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)
#: The values of an agent's ``state_reliability`` parameter and the reader QoS of each.
STATE_READERS = {'reliable': STATES_QOS, 'best_effort': NEWEST_QOS}


#: Environment variable: ``off`` starts the project's nodes without their parameter services
#: and type description service (set by ``coverage run`` for its own processes; by-hand
#: nodes keep them, for ``ros2 param``). Seven services are 14 of an agent's 22 DDS
#: endpoints: every participant discovers every endpoint of every other, and destroys and
#: announces each at the end, so at N = 50 one process per robot they were most of the
#: discovery traffic at start and of the teardown at the stop.
NODE_SERVICES_ENV = 'COVERAGE_NODE_SERVICES'


def node_options(*overrides: Parameter) -> dict[str, Any]:
    """Keyword arguments of ``Node.__init__`` for the project's nodes: the parameter
    ``overrides``, and no parameter or type description services when NODE_SERVICES_ENV
    says ``off``.
    """
    import os
    if os.environ.get(NODE_SERVICES_ENV, 'on') != 'off':
        return {'parameter_overrides': list(overrides)}
    return {'start_parameter_services': False,
            'parameter_overrides': [*overrides,
                                    Parameter('start_type_description_service', value=False)]}


def to_time(seconds: float) -> Time:
    """builtin_interfaces/Time of a time in seconds (>= 0)."""
    sec, nanosec = split_seconds(seconds)
    return Time(sec=sec, nanosec=nanosec)


def declare(node: Node, name: str, default: Any, description: str,
            read_only: bool = False) -> Any:
    """Declare one parameter with a descriptor and return its value (lists as lists)."""
    descriptor = ParameterDescriptor(description=description, read_only=read_only)
    value = node.declare_parameter(name, default, descriptor).value
    return list(value) if isinstance(value, (list, tuple)) or hasattr(value, 'tolist') \
        else value


def end_process(node: Any, code: int) -> None:
    """End the process of ``node`` (run by :func:`run_node`) with exit code ``code``: its
    loop returns once the callback that calls this has finished, before any other runs.
    """
    node.exit_code = code
    stop = getattr(node, 'stop_future', None)
    if stop is not None and not stop.done():
        stop.set_result(code)


def _flush(nodes: list[Any]) -> None:
    """Let the readers acknowledge what the nodes published, for at most FLUSH_TIMEOUT: a
    node that ends by itself (the simulator after its last tick) hands its last samples to
    the asynchronous sender.
    """
    import time

    from rclpy.duration import Duration
    deadline = time.monotonic() + FLUSH_TIMEOUT
    for n in nodes:
        for pub in list(n.publishers):
            left = deadline - time.monotonic()
            if left > 0:
                pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))


def run_node(factory: Any, label: str, args: list[str] | None = None,
             on_exit: Any = None) -> int:
    """The Jazzy main() of every node: init, spin, shut down; returns the exit code.

    ``factory()`` builds the node; a node that hosts others lists them in ``hosted_nodes``
    (the agent container) and they are spun by the same executor. Invalid parameters
    (ValueError from ``factory``, or a value of the wrong type rclpy refuses) give 2 with a
    message naming them. A node ends the process
    with :func:`end_process` (which sets its ``exit_code``) or by raising SystemExit(code);
    ``on_exit(node)`` runs before the nodes are destroyed (the recorder closes its bag there),
    then each node's ``farewell()`` if it has one (what it says at its end). A process stopped
    by SIGINT or SIGTERM then ends at once (``os._exit``), without destroying its nodes; one
    that ends by itself destroys them and shuts rclpy down.

    The executor is rclpy's EventsExecutor (C++): it costs 2.5x less CPU per received message
    than the SingleThreadedExecutor (DESIGN s2; ``coverage bench`` table 4). Its blocking
    ``spin()`` runs no timers and ignores SIGINT in rclpy 7.1.6; ``spin_until_future_complete``
    with a timeout runs steady-clock timers and returns when the future (completed by
    :func:`end_process`) is done or the timeout has passed. SIGINT and SIGTERM go to this
    function's own handler, which only records them: the loop ends within SPIN_TIMEOUT
    (below, why not as KeyboardInterrupt). It handles every event in C++, where
    ``spin_once`` returned to Python after each one (two context checks and a scan of the
    nodes per received message: a fifth of the recorder's CPU).
    """
    import faulthandler
    import os
    import signal
    import sys

    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental import EventsExecutor
    from rclpy.task import Future

    # Asynchronous publication: publish() hands the sample to Fast DDS' sender thread instead
    # of writing to every reader in the caller's thread (an AgentState to 19 readers blocked
    # for 1.2 ms; 60 us asynchronous). Set before the participant exists; a caller's own
    # setting wins: coverage run's lockstep runs publish synchronously, bound by CPU and not
    # by latency (coverage_sim.tools.run_setup.PUBLICATION_MODE).
    os.environ.setdefault('RMW_FASTRTPS_PUBLICATION_MODE', 'ASYNCHRONOUS')
    # SIGUSR1 writes the stack of every thread to stderr (the node's log) and the node goes
    # on: the runner asks the live agents so when a run fails (DUMP_SIGNAL).
    faulthandler.register(DUMP_SIGNAL, all_threads=True)
    rclpy.init(args=args)
    executor = EventsExecutor()
    nodes: list[Any] = []
    code = 0
    # SIGINT and SIGTERM only ask the loop to stop (it looks every SPIN_TIMEOUT): raised as
    # KeyboardInterrupt, a signal came into whatever Python code ran, also inside the
    # executor's C++ update of its entities (a waitable's get_num_entities), which it left
    # half done; at its destruction rclpy then aborted ("Destroying callback manager with
    # callbacks remaining") or crashed: 5 of 40 recorders signalled as they started.
    signals: list[int] = []
    for number in (signal.SIGINT, signal.SIGTERM):
        signal.signal(number, lambda received, _frame: signals.append(received))
    try:
        node = factory()
        nodes = [node, *getattr(node, 'hosted_nodes', [])]
        stop = Future()
        for n in nodes:
            n.stop_future = stop
            executor.add_node(n)
        while rclpy.ok() and not signals:
            executor.spin_until_future_complete(stop, timeout_sec=SPIN_TIMEOUT)
            requested = [n.exit_code for n in nodes if getattr(n, 'exit_code', None) is not None]
            if requested:
                code = int(requested[0])
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        signals.append(signal.SIGINT)
    except (ValueError, ParameterException) as exc:   # a value, or a type rclpy refused
        print(f'{label}: invalid parameter: {exc}', file=sys.stderr)
        code = 2
    except SystemExit as exc:
        code = int(exc.code or 0)
    except Exception:  # noqa: BLE001 - rclpy's RCLError is not public; re-raised below
        # SIGTERM/SIGINT can shut the context down while the executor waits; rclpy then may
        # raise RCLError instead of ExternalShutdownException. Anything else with a valid
        # context is a real error.
        if rclpy.ok():
            raise
    finally:
        # on_exit first (the recorder closes its bag): nothing after it may keep it from
        # running, and no callback runs once the loop has ended.
        if nodes and on_exit is not None:
            on_exit(nodes[0])
        if code == 0 and not signals and rclpy.ok():
            _flush(nodes)
        # Nothing is lost from here on: a hang is cut short (SHUTDOWN_GRACE), with the stack
        # of every thread in the log. faulthandler's watchdog is a C thread: it fires even
        # when the main thread waits in native code holding the GIL.
        faulthandler.dump_traceback_later(
            SHUTDOWN_GRACE if signals or not rclpy.ok() else SELF_END_GRACE, exit=True)
        executor.shutdown()
        for n in reversed(nodes):
            farewell = getattr(n, 'farewell', None)
            if farewell is not None:
                farewell()
        if signals:
            # Stopped from outside (the run ends, or Ctrl-C): the process ends here, as
            # SIGKILL would end it for DDS (the other participants drop it at its lease's
            # end), without destroying its entities one by one. Each destruction publishes
            # a graph update to every participant, and at N = 50 one process per robot the
            # 50 processes' updates and interpreter teardowns made the median process exit
            # 3.9 s after SIGINT (1 of 52 hung 5 s in destroy_node); ended here, 0.4 s
            # (docs/architecture.md). Nothing is lost: no callback runs any more, on_exit
            # has run (the recorder's bag is closed) and the logs are flushed.
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
        for n in reversed(nodes):
            n.destroy_node()
        rclpy.try_shutdown()
        faulthandler.cancel_dump_traceback_later()
    return code
