"""Metrics of a recorded run, from the bag alone (odometry and the stored scenario).

One implementation for ``coverage run`` (its summary.json) and ``coverage analyze``.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray
from rosbags.rosbag2 import Reader

from coverage_agents.ros_math import from_stamp, quaternion_to_yaw
from coverage_sim.bagtypes import coverage_typestore
from coverage_sim.mcap_stream import StreamResult, iter_messages
from coverage_sim.metrics import ContactCounter, converged_time, coverage_frame, finite_or_none
from coverage_sim.scenario import Scenario, load_scenario

SCENARIO_TOPIC = '/coverage/scenario'
SIM_STATUS_TOPIC = '/coverage/sim_status'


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
    warnings: list[str]
    live: NDArray[np.bool_] | None = None   # (T, n): not dropped by the simulator at tick


def bag_messages(path: Path, topics: set[str] | None = None
                 ) -> tuple[Iterator[tuple[str, str, bytes]], dict[str, int], list[str]]:
    """(messages as (topic, type, CDR), message count per topic, warnings) of a bag.

    A complete bag is read through its index (rosbags). A bag whose writer did not finish
    (no metadata.yaml, no MCAP summary, a file cut mid-record) is read sequentially up to
    its last complete record, with a warning.
    """
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:  # noqa: BLE001 - any index problem: fall back to streaming
        files = sorted(path.glob('*.mcap'))
        if not files:
            raise BagError(f'{path}: not a readable rosbag2 directory ({exc})') from None
        result = StreamResult()
        counts: dict[str, int] = {}
        msgs = []
        for f in files:
            for topic, msgtype, _, data in iter_messages(f, result):
                counts[topic] = counts.get(topic, 0) + 1
                if topics is None or topic in topics:
                    msgs.append((topic, msgtype, data))
        warning = (f'{path}: the bag was not closed ({exc}); read {result.messages} messages '
                   f'sequentially' + (', the file ends mid-record' if result.truncated else ''))
        return iter(msgs), counts, [warning]
    counts = {c.topic: c.msgcount for c in reader.connections}
    conns = [c for c in reader.connections if topics is None or c.topic in topics]

    def gen() -> Iterator[tuple[str, str, bytes]]:
        try:
            for conn, _, raw in reader.messages(connections=conns):
                yield conn.topic, conn.msgtype, raw
        finally:
            reader.close()
    return gen(), counts, []


def read_bag(path: str | Path) -> RunData:
    """Read a rosbag2 directory written by the recorder (or with the same topics), or a run
    directory holding one in bag/. Ticks where some robot's odometry is missing (the end of a
    truncated bag) are left out.
    """
    path = Path(path)
    if (path / 'bag').is_dir():
        path = path / 'bag'
    if not path.is_dir():
        raise BagError(f'{path}: no such bag directory')
    store = coverage_typestore()
    scenario_msgs, counts, warnings = bag_messages(path, {SCENARIO_TOPIC})
    scenario_text = None
    for _, msgtype, raw in scenario_msgs:
        scenario_text = store.deserialize_cdr(raw, msgtype).data
    if scenario_text is None:
        raise BagError(f'{path}: no {SCENARIO_TOPIC} message; the bag does not say which '
                       f'scenario it recorded')
    scenario = load_scenario(yaml.safe_load(scenario_text))
    n = scenario.n_robots
    missing = [f'/robot_{i}/odom' for i in range(n) if f'/robot_{i}/odom' not in counts]
    if missing:
        raise BagError(f'{path}: missing topics {missing}')
    rate = scenario.control_rate
    odom: dict[tuple[int, int], tuple[float, ...]] = {}
    torques: dict[tuple[int, int], tuple[float, float]] = {}
    wanted = {f'/robot_{i}/{kind}' for i in range(n) for kind in ('odom', 'wheel_torques')}
    messages, _, _ = bag_messages(path, wanted | {SIM_STATUS_TOPIC})
    dropped_at: dict[int, list[int]] = {}
    for topic, msgtype, raw in messages:
        msg = store.deserialize_cdr(raw, msgtype)
        if topic == SIM_STATUS_TOPIC:
            status = json.loads(msg.data)
            dropped_at[int(status['tick'])] = [int(i) for i in status.get('dropped', [])]
            continue
        i = int(topic.split('/')[1].split('_')[1])
        k = int(round(from_stamp(msg.header.stamp) * rate))
        if topic.endswith('/odom'):
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            odom[(k, i)] = (p.x, p.y, quaternion_to_yaw(q.x, q.y, q.z, q.w),
                            msg.twist.twist.linear.x, msg.twist.twist.angular.z)
        else:
            torques[(k, i)] = (msg.right, msg.left)
    if not odom:
        raise BagError(f'{path}: no odometry recorded')
    ticks = sorted({k for k, _ in odom})
    complete = [k for k in ticks if all((k, i) in odom for i in range(n))]
    if len(complete) < len(ticks):
        warnings.append(f"{path}: {len(ticks) - len(complete)} tick(s) without every robot's "
                        f'odometry left out')
    states = np.array([[odom[(k, i)] for i in range(n)] for k in complete])
    tq = np.array([[torques.get((k, i), (math.nan, math.nan)) for i in range(n)]
                   for k in complete])
    live = np.ones((len(complete), n), dtype=bool)
    for row, k in enumerate(complete):
        live[row, dropped_at.get(k, [])] = False
    return RunData(scenario=scenario, t=np.array(complete) / rate, states=states, torques=tq,
                   topic_counts=counts, warnings=warnings, live=live)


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


def progress_bar(done: int, total: int, unit: str) -> None:
    """Redraw the progress bar of ``coverage analyze`` on stderr (about 20 steps; the last,
    ``done == total``, ends the line).
    """
    if done != total and (done - 1) % max(1, total // 20):
        return
    bar = '#' * int(30 * done / total)
    sys.stderr.write(f'\r[coverage analyze] [{bar:<30}] {done}/{total} {unit}'
                     + ('\n' if done == total else ''))
    sys.stderr.flush()


def compute_metrics(data: RunData, progress: bool = False) -> Metrics:
    """H, MSE, minimum distance and collisions at every recorded tick (``progress``: a
    progress bar on stderr for long bags).
    """
    sc = data.scenario
    total = len(data.states)
    counter = ContactCounter(np.full(sc.n_robots, sc.radius), sc.domain)
    hs, mses, dmins, colls = [], [], [], []
    frame = None
    live = data.live if data.live is not None else np.ones(data.states.shape[:2], dtype=bool)
    for k, s in enumerate(data.states):
        if progress and total > 200:
            progress_bar(k + 1, total, 'ticks')
        # Coverage of the robots still in the team; contacts with dropped ones still count.
        frame = coverage_frame(s[live[k], :2], sc.domain, sc.density)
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
        'dropped_robots': ([] if data.live is None else
                           [int(i) for i in np.nonzero(~data.live.all(axis=0))[0]]),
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


def analyze(path: str | Path, out: str | Path | None = None, figures: bool = False,
            progress: bool = False, video: str | None = None) -> dict[str, Any]:
    """Analyse a run directory or bag; write summary.json, metrics.csv, (``figures``)
    figures/*.png and (``video``: auto, mp4 or gif) the animation figures/run.mp4 or .gif
    into ``out``. Warnings (a truncated bag) go to stderr and into the summary.
    """
    data = read_bag(path)
    for warning in data.warnings:
        print(f'[coverage analyze] warning: {warning}', file=sys.stderr)
    metrics = compute_metrics(data, progress=progress)
    result = summary(data, metrics, warnings=data.warnings)
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        write_metrics_csv(metrics, out / 'metrics.csv')
        (out / 'summary.json').write_text(json.dumps(result, indent=2) + '\n')
        if figures:
            from coverage_sim.figures import write_figures
            write_figures(data, metrics, out / 'figures')
        if video is not None:
            from coverage_sim.animation import write_video
            path = write_video(data, metrics, out / 'figures', video, progress=progress)
            print(f'[coverage analyze] animation: {path}', file=sys.stderr)
    return result
