"""Metrics of a recorded run, from the bag alone (odometry and the stored scenario).

One implementation for ``coverage run`` (its summary.json) and ``coverage analyze``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray
from rosbags.rosbag2 import Reader

from coverage_sim.metrics import ContactCounter, converged_time, coverage_frame, finite_or_none
from coverage_sim.scenario import Scenario, load_scenario

SCENARIO_TOPIC = '/coverage/scenario'


class BagError(ValueError):
    """A bag that cannot be analysed; the message says why."""


@dataclass(frozen=True)
class RunData:
    """What a bag holds, per tick: t (T,), states (T, n, 5) of x, y, theta, v, w, torques
    (T, n, 2) (NaN where none was recorded), and the scenario.
    """

    scenario: Scenario
    t: NDArray[np.float64]
    states: NDArray[np.float64]
    torques: NDArray[np.float64]
    topic_counts: dict[str, int]


def _typestore() -> Any:
    from coverage_sim.recorder_node import coverage_typestore
    return coverage_typestore()


def read_bag(path: str | Path) -> RunData:
    """Read a rosbag2 directory written by the recorder (or with the same topics)."""
    path = Path(path)
    if (path / 'bag').is_dir():
        path = path / 'bag'
    store = _typestore()
    with Reader(path) as reader:
        topics = {c.topic: c for c in reader.connections}
        counts = {c.topic: c.msgcount for c in reader.connections}
        if SCENARIO_TOPIC not in topics:
            raise BagError(f'{path}: no {SCENARIO_TOPIC} topic; the bag does not say which '
                           f'scenario it recorded')
        scenario_text = None
        for conn, _, raw in reader.messages(connections=[topics[SCENARIO_TOPIC]]):
            scenario_text = store.deserialize_cdr(raw, conn.msgtype).data
        scenario = load_scenario(yaml.safe_load(scenario_text))
        n = scenario.n_robots
        missing = [f'/robot_{i}/odom' for i in range(n) if f'/robot_{i}/odom' not in topics]
        if missing:
            raise BagError(f'{path}: missing topics {missing}')
        rate = scenario.control_rate
        odom: dict[tuple[int, int], tuple[float, ...]] = {}
        torques: dict[tuple[int, int], tuple[float, float]] = {}
        wanted = [topics[f'/robot_{i}/odom'] for i in range(n)] + \
            [topics[t] for t in (f'/robot_{i}/wheel_torques' for i in range(n)) if t in topics]
        for conn, _, raw in reader.messages(connections=wanted):
            msg = store.deserialize_cdr(raw, conn.msgtype)
            i = int(conn.topic.split('/')[1].split('_')[1])
            stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
            k = int(round(stamp * rate))
            if conn.topic.endswith('/odom'):
                p, q = msg.pose.pose.position, msg.pose.pose.orientation
                yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y ** 2 + q.z ** 2))
                odom[(k, i)] = (p.x, p.y, yaw, msg.twist.twist.linear.x, msg.twist.twist.angular.z)
            else:
                torques[(k, i)] = (msg.right, msg.left)
    if not odom:
        raise BagError(f'{path}: no odometry recorded')
    ticks = sorted({k for k, _ in odom})
    complete = [k for k in ticks if all((k, i) in odom for i in range(n))]
    states = np.array([[odom[(k, i)] for i in range(n)] for k in complete])
    tq = np.array([[torques.get((k, i), (math.nan, math.nan)) for i in range(n)]
                   for k in complete])
    return RunData(scenario=scenario, t=np.array(complete) / rate, states=states, torques=tq,
                   topic_counts=counts)


@dataclass(frozen=True)
class Metrics:
    """Per-tick metrics of a run."""

    t: NDArray[np.float64]
    H: NDArray[np.float64]
    mse: NDArray[np.float64]
    min_distance: NDArray[np.float64]
    collisions: NDArray[np.int64]       # cumulative
    boundary_exits: int
    max_error_final: float


def compute_metrics(data: RunData) -> Metrics:
    """H, MSE, minimum distance and collisions at every recorded tick."""
    sc = data.scenario
    counter = ContactCounter(np.full(sc.n_robots, sc.radius), sc.domain)
    hs, mses, dmins, colls = [], [], [], []
    frame = None
    for s in data.states:
        frame = coverage_frame(s[:, :2], sc.domain, sc.density)
        counter.update(s[:, :2])
        hs.append(frame.H)
        mses.append(frame.mse)
        dmins.append(frame.min_distance)
        colls.append(counter.collisions)
    assert frame is not None
    return Metrics(t=data.t, H=np.array(hs), mse=np.array(mses), min_distance=np.array(dmins),
                   collisions=np.array(colls), boundary_exits=counter.boundary_exits,
                   max_error_final=float(frame.errors.max()))


def summary(data: RunData, metrics: Metrics, **extra: Any) -> dict[str, Any]:
    """The keys of summary.json (SI units); ``extra`` adds or overrides run facts."""
    out: dict[str, Any] = {
        'scenario': data.scenario.name,
        'n_robots': data.scenario.n_robots,
        'seed': data.scenario.seed,
        'mode': data.scenario.mode,
        'sim_time_s': float(metrics.t[-1]),
        'wall_time_s': None,
        'real_time_factor': None,
        'H_initial': float(metrics.H[0]),
        'H_final': float(metrics.H[-1]),
        'mse_initial': float(metrics.mse[0]),
        'mse_final': float(metrics.mse[-1]),
        'converged_time_s': converged_time(metrics.t, metrics.mse),
        'min_pair_distance_m': finite_or_none(float(metrics.min_distance.min())),
        'collisions': int(metrics.collisions[-1]),
        'boundary_exits': metrics.boundary_exits,
        'max_error_final_m': metrics.max_error_final,
        'dropped_robots': [],
        'ticks': int(len(metrics.t)),
    }
    out.update(extra)
    return out


def write_metrics_csv(metrics: Metrics, path: Path) -> None:
    """metrics.csv: t, H, MSE, min distance, collisions so far."""
    rows = np.column_stack([metrics.t, metrics.H, metrics.mse, metrics.min_distance,
                            metrics.collisions])
    np.savetxt(path, rows, delimiter=',', header='t_s,H,mse_m2,min_distance_m,collisions',
               comments='', fmt=['%.6f', '%.12e', '%.12e', '%.9f', '%d'])


def analyze(path: str | Path, out: str | Path | None = None) -> dict[str, Any]:
    """Analyse a run directory or bag; write summary.json and metrics.csv into ``out``."""
    data = read_bag(path)
    metrics = compute_metrics(data)
    result = summary(data, metrics)
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        write_metrics_csv(metrics, out / 'metrics.csv')
        (out / 'summary.json').write_text(json.dumps(result, indent=2) + '\n')
    return result
