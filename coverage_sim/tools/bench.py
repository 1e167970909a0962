"""``coverage bench --out DIR``: how many robots, how fast. Tables printed and written as CSV
and markdown into DIR, each a median over repeats with its spread, all in one run.

1. agent step vs neighbours, per integration method, with the centroid error;
2. centroid accuracy vs cost: the exact method against the grid method at several spacings;
3. whole-swarm step (every robot's own cell and centroid) against a centralized baseline
   (scipy.spatial.Voronoi of the points mirrored across the square's edges, same integration);
4. the transport ceiling: a bare rclpy swarm of N processes publishing at rate f to one
   shared topic and subscribed to it, receptions per second and CPU per reception;
5. the ROS system end to end: lockstep real-time factor, wall time per tick, receptions per
   second, CPU per tick by role in steady state (start-up excluded) and peak memory, one
   process per robot and in container mode; and a figure of the real-time factor against N;
6. the peer: CoverageControl (C++/CGAL, raster centroids) on its own scenario against our
   whole-swarm step, side by side in this process, both checked cell by cell against adaptive
   quadrature (coverage_sim/tools/peer.py; ``make bench-peer`` installs the peer);
7. real time: s3_bimodal (--rt-case) on the wall clock per N (and seed): real-time factor, command
   lateness (p50, p99, max; the share within one period), command timeouts, collisions,
   boundary exits, final MSE and the largest |w|;
9. A/B (only when asked for: ``--only 9``): the CPU per tick of each role with and without a
   scenario override (``--ab KEY=VALUE``), the two runs of each pair side by side
   (coverage_sim/tools/bench_ab.py).

A table that fails (a child that hangs past its timeout is ended by its PID) writes why into
DIR/<table>.failed.txt; the other tables are still measured and written.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from coverage_agents.core.bench_core import bench as agent_step_bench
from coverage_agents.core.density import density_from_config
from coverage_agents.core.geometry import Cell, ConvexDomain, voronoi_cell
from coverage_agents.core.integration import CellMoments, cell_moments, cells_moments
from coverage_sim.tools.bench_report import (
    META_FILE,
    TABLES_FILE,
    meta_of,
    register,
    render,
    write_meta,
    write_report,
    write_table,
)

BIMODAL = density_from_config({'type': 'gaussian_mixture', 'components': [
    {'mean': [1 / 3, 1 / 3], 'sigma': 0.18}, {'mean': [5 / 3, 5 / 3], 'sigma': 0.18}]})
SQUARE = ConvexDomain.rectangle(2.0, 2.0)


def median_spread(samples: Sequence[float]) -> tuple[float, float, float]:
    """(median, min, max)."""
    return statistics.median(samples), min(samples), max(samples)


def busy_loop(count: int) -> tuple[float, float]:
    """(wall, CPU) seconds of ``count`` additions in pure Python."""
    wall, cpu = time.perf_counter(), time.process_time()
    total = 0
    for i in range(count):
        total += i
    return time.perf_counter() - wall, time.process_time() - cpu


def machine_capacity(count: int = 2_000_000, rounds: int = 3) -> dict[str, float]:
    """How much CPU this machine gives right now: a busy loop alone, then one loop per core
    at once (medians over ``rounds``). ``effective_cores`` = cores * alone / together (wall):
    2 on two free cores, about 1 when a virtual machine's host gives it one core's worth.
    ``cpu_share`` is CPU over wall time of the loops run together: below 1, the loops were
    runnable but not running (the host took the time; no steal shows in /proc/stat here).
    """
    import multiprocessing
    cores = os.cpu_count() or 1
    alone, together, share = [], [], []
    with multiprocessing.get_context('spawn').Pool(cores) as pool:
        pool.map(busy_loop, [1000] * cores)           # the workers started
        for _ in range(rounds):
            alone.append(busy_loop(count)[0])
            t0 = time.perf_counter()
            runs = pool.map(busy_loop, [count] * cores)
            together.append(time.perf_counter() - t0)
            share.append(sum(c for _, c in runs) / sum(w for w, _ in runs))
    one, all_ = statistics.median(alone), statistics.median(together)
    return {'cores': cores, 'loop_alone_s': one, 'loops_together_s': all_,
            'effective_cores': cores * one / all_, 'cpu_share': statistics.median(share)}


def capacity_line(when: str) -> str:
    """One line of the bench's report: the machine's capacity ``when`` (start, end)."""
    c = machine_capacity()
    return (f'Machine at the {when}: {c["cores"]} cores, {c["effective_cores"]:.2f} effective '
            f'(one busy loop alone {1e3 * c["loop_alone_s"]:.0f} ms, one per core at once '
            f'{1e3 * c["loops_together_s"]:.0f} ms, CPU share {c["cpu_share"]:.2f}); '
            f'wall-clock numbers (real-time factors) scale with it, CPU per tick does not.\n')


def timed(fn: Callable[[], Any], repeats: int) -> list[float]:
    """Wall seconds of ``repeats`` calls."""
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


# -- 1, 2: one agent -------------------------------------------------------------------------
def table_agent_step(out: Path, repeats: int) -> str:
    """Agent step time vs neighbours, per method."""
    rows = []
    for k in (5, 19, 49, 99):
        for method in ('exact', 'grid'):
            runs = [agent_step_bench(k, method, repeats=100, seed=r) for r in range(repeats)]
            med, lo, hi = median_spread([ms for ms, _ in runs])
            rows.append([k, method, med, lo, hi, statistics.fmean(e for _, e in runs)])
    return write_table(out, 'agent_step', ['neighbours', 'method', 'median_ms', 'min_ms',
                                           'max_ms', 'centroid_error_m'], rows,
                       '1. Agent step (cell + centroid + control law)')


def table_accuracy(out: Path, repeats: int) -> str:
    """Centroid error and cost of the grid method vs the exact method."""
    rng = np.random.default_rng(0)
    cells = []
    for _ in range(40):
        pts = rng.uniform(0, 2, (20, 2))
        cells.append(voronoi_cell(pts[0], pts[1:], SQUARE))
    exact = [cell_moments(c.polygon, c.generator, BIMODAL).centroid for c in cells]
    rows = []
    t = timed(lambda: [cell_moments(c.polygon, c.generator, BIMODAL) for c in cells], repeats)
    med, lo, hi = median_spread([1e3 * x / len(cells) for x in t])
    rows.append(['exact', '', med, lo, hi, 0.0])
    for h in (0.04, 0.02, 0.01, 0.005, 0.0025):
        t = timed(lambda h=h: [cell_moments(c.polygon, c.generator, BIMODAL, 'grid', h)
                               for c in cells], repeats)
        med, lo, hi = median_spread([1e3 * x / len(cells) for x in t])
        err = statistics.fmean(math.dist(e, cell_moments(c.polygon, c.generator, BIMODAL,
                                                         'grid', h).centroid)
                               for e, c in zip(exact, cells, strict=True))
        rows.append(['grid', h, med, lo, hi, err])
    return write_table(out, 'accuracy', ['method', 'grid_m', 'median_ms_per_cell', 'min_ms',
                                         'max_ms', 'mean_centroid_error_m'], rows,
                       '2. Centroid accuracy vs cost (exact = error reference)')


# -- 3: the swarm ----------------------------------------------------------------------------
def centralized_cells(pts: np.ndarray) -> list[np.ndarray]:
    """Voronoi cells of the points in the 2 m square by scipy with mirrored points."""
    from scipy.spatial import Voronoi
    n = len(pts)
    mirrored = np.vstack([pts, pts * [-1, 1], pts * [1, -1], [4, 0] + pts * [-1, 1],
                          [0, 4] + pts * [1, -1]])
    vor = Voronoi(mirrored)
    cells = []
    for i in range(n):
        region = vor.regions[vor.point_region[i]]
        poly = vor.vertices[region]
        centre = poly.mean(axis=0)
        order = np.argsort(np.arctan2(poly[:, 1] - centre[1], poly[:, 0] - centre[0]))
        cells.append(np.clip(poly[order], 0.0, 2.0))
    return cells


def table_swarm(out: Path, repeats: int) -> str:
    """Whole-swarm step: decentralized (each robot its own cell) vs centralized."""
    rows = []
    for n in (20, 100, 200, 500):
        pts = np.random.default_rng(n).uniform(0.0, 2.0, (n, 2))

        def decentralized(pts: np.ndarray = pts) -> None:
            for i in range(len(pts)):
                c = voronoi_cell(pts[i], np.delete(pts, i, 0), SQUARE)
                cell_moments(c.polygon, c.generator, BIMODAL)

        def centralized(pts: np.ndarray = pts) -> None:
            for i, poly in enumerate(centralized_cells(pts)):
                cell_moments(tuple(map(tuple, poly)), tuple(pts[i]), BIMODAL)

        reps = max(1, repeats if n <= 100 else repeats // 2)
        centralized()   # warm-up: scipy's first Voronoi call pays its imports
        d_med, d_lo, d_hi = median_spread([1e3 * x for x in timed(decentralized, reps)])
        c_med, c_lo, c_hi = median_spread([1e3 * x for x in timed(centralized, reps)])
        rows.append([n, d_med, d_lo, d_hi, c_med, c_lo, c_hi, d_med / c_med])
    return write_table(out, 'swarm_step', ['N', 'decentralized_ms', 'min', 'max',
                                           'centralized_ms', 'min', 'max', 'ratio'], rows,
                       '3. Whole-swarm step: every robot its own cell vs scipy Voronoi')


# -- 6: the peer ----------------------------------------------------------------------------
def swarm_cells(pts: list[tuple[float, float]], domain: ConvexDomain,
                reach: float = 3.0) -> list[Cell]:
    """Every robot's own cell, as each robot computes it from the robots within its range.

    The range is ``reach`` mean spacings (sqrt(area / N)); a robot whose cell the range does
    not certify exact (:func:`voronoi_cell`) computes it again from all the others, so every
    cell is the exact Voronoi cell.
    """
    from scipy.spatial import cKDTree
    n = len(pts)
    r = reach * math.sqrt(domain.area / max(n, 1))
    near = cKDTree(np.asarray(pts, dtype=float).reshape(n, 2)).query_ball_point(pts, r)
    cells = []
    for i in range(n):
        cell = voronoi_cell(pts[i], [pts[j] for j in near[i] if j != i], domain, known_range=r)
        if not cell.exact:
            cell = voronoi_cell(pts[i], pts[:i] + pts[i + 1:], domain)
        cells.append(cell)
    return cells


def peer_row(core: Any, params: dict[str, float], n: int, seed: int, reps: int,
             check: int) -> list[Any]:
    """One row of table 6: timings, our errors, and the peer's when it is there."""
    from coverage_sim.tools import peer
    from coverage_sim.tools.quadrature import reference_moments
    sc = peer.scenario(n, seed, params)
    pts = [(float(x), float(y)) for x, y in sc.robots]
    dens = sc.density

    def swarm() -> tuple[list[Cell], list[CellMoments]]:
        cells = swarm_cells(pts, sc.domain)
        return cells, cells_moments([c.polygon for c in cells], [c.generator for c in cells],
                                    dens)

    def per_robot() -> None:
        for c in swarm_cells(pts, sc.domain):
            cell_moments(c.polygon, c.generator, dens)

    cells, ours = swarm()     # also the warm-up
    per_robot()
    system = peer.PeerSystem(core, sc) if core is not None else None
    steps: list[Callable[[], Any]] = [swarm, per_robot] + ([system.step] if system else [])
    for step in steps[2:]:
        step()                # warm-up
    times: list[list[float]] = [[] for _ in steps]
    for _ in range(reps):     # interleaved, so that both see the same machine
        for step, t in zip(steps, times, strict=True):
            t += timed(step, 1)
    s_med, s_lo, s_hi = median_spread([1e3 * x for x in times[0]])
    r_med = statistics.median([1e3 * x for x in times[1]])
    checked = range(n) if check <= 0 else range(min(n, check))
    refs = {i: reference_moments(cells[i].polygon, dens, cells[i].generator) for i in checked}
    ref_c = {i: r[1:3] / r[0] for i, r in refs.items()}
    mass_err = max(abs(ours[i].mass - r[0]) / r[0] for i, r in refs.items())
    cent_err = max(math.dist(ours[i].centroid or (math.nan, math.nan), ref_c[i])
                   / max(cells[i].radius, 1e-300) for i in refs)
    row: list[Any] = [n, len(refs), s_med, s_lo, s_hi, r_med, mass_err, cent_err]
    if system is None:
        return row + [math.nan] * 8
    p_med, p_lo, p_hi = median_spread([1e3 * x for x in times[2]])
    p_mass, p_cent = system.moments(system.step())
    p_dist = [math.dist(p_cent[i], ref_c[i]) for i in refs]
    p_merr = [abs(p_mass[i] - r[0]) / r[0] for i, r in refs.items()]
    return row + [p_med, p_lo, p_hi, s_med / p_med, statistics.median(p_dist), max(p_dist),
                  statistics.median(p_merr), max(p_merr)]


def table_peer(out: Path, repeats: int, sizes: Sequence[int], check: int,
               threads: int = 0, seed: int = 0) -> str:
    """CoverageControl's step against ours on its scenario, and both against dblquad.

    ``threads`` > 0 sets the peer's OpenMP threads (OMP_NUM_THREADS, before it is loaded);
    0 leaves its default (one per core). Ours runs on one core.
    """
    from coverage_sim.tools import peer
    if threads > 0:
        os.environ['OMP_NUM_THREADS'] = str(threads)
    core, info = peer.load_peer()
    omp = os.environ.get('OMP_NUM_THREADS', f'default: {os.cpu_count()} cores')
    params = peer.parameters(core)
    rows = [peer_row(core, params, n, seed + n, max(3, repeats), check) for n in sizes]
    title = (f'6. Peer: CoverageControl {info if core is None else "v" + info} on its '
             f'scenario ({int(params["pWorldMapSize"])} m square, '
             f'{int(params["pNumGaussianFeatures"])} Gaussians, sigma {params["pMinSigma"]:g}-'
             f'{params["pMaxSigma"]:g} m, scale {params["pMinPeak"]:g}-{params["pMaxPeak"]:g})'
             f', peer OpenMP threads {omp}; timings interleaved; errors against dblquad on'
             f' the checked cells, centroid error of ours relative to the cell radius')
    if core is None:
        title += f'. PEER ABSENT: {info}; only our side was measured'
    return write_table(out, 'peer', [
        'N', 'cells_checked', 'ours_swarm_ms', 'min', 'max', 'ours_per_robot_ms',
        'ours_max_rel_mass_err', 'ours_max_rel_centroid_err', 'peer_ms', 'min', 'max',
        'ours_swarm_over_peer', 'peer_centroid_err_median_m', 'peer_centroid_err_max_m',
        'peer_rel_mass_err_median', 'peer_rel_mass_err_max'], rows, title)


def parser() -> argparse.ArgumentParser:
    """The options of ``coverage bench``."""
    ap = argparse.ArgumentParser(prog='coverage bench', description=__doc__.split('\n')[0])
    ap.add_argument('--out', required=True)
    ap.add_argument('--report', metavar='FILE',
                    help='also write this report (e.g. docs/performance.md) with the data '
                         'beside it (docs/performance/), rendered from the data alone')
    ap.add_argument('--repeats', type=int, default=5)
    ap.add_argument('--sizes', default='5,20,50,100', help='N of table 5')
    ap.add_argument('--container', default='10',
                    help='K of container mode in table 5 (a list: 10,50)')
    ap.add_argument('--single-max', type=int, default=50,
                    help='largest N also run with one process per robot')
    ap.add_argument('--duration', type=float, default=2.0, help='sim seconds per system run')
    ap.add_argument('--transport-n', type=int, default=20)
    ap.add_argument('--transport-rates', default='20,50,100,200')
    ap.add_argument('--transport-seconds', type=float, default=5.0)
    ap.add_argument('--peer-sizes', default='20,50,100,200', help='N of table 6')
    ap.add_argument('--peer-check', type=int, default=0,
                    help='cells per N checked against dblquad in table 6 (0: every cell)')
    ap.add_argument('--peer-threads', type=int, default=0,
                    help="the peer's OpenMP threads in table 6 (0: its default)")
    ap.add_argument('--rt-sizes', default='5:1,10:1,20:1',
                    help='N:K of table 7 (K robots per process)')
    ap.add_argument('--rt-case', default='s3_bimodal',
                    help='scenario of table 7 (50 robots of s3 do not fit the square: use '
                         's1_bimodal for N = 50)')
    ap.add_argument('--rt-duration', type=float, default=10.0, help='sim seconds, table 7')
    ap.add_argument('--rt-seeds', type=int, default=1, help='seeds 1..S per N, table 7')
    ap.add_argument('--only', default='1,2,3,4,5,6,7',
                    help='which tables (5 and 7 always measure 4 first, their ceiling; 5 '
                         'also gives table 8, the cost model)')
    ap.add_argument('--ab', action='append', default=[], metavar='KEY=VALUE',
                    help='table 9: the override of run B of each pair, e.g. --ab '
                         'authentication=off (none: an A/A, the noise floor)')
    ap.add_argument('--ab-pairs', type=int, default=6, help='pairs of table 9')
    ap.add_argument('--ab-n', type=int, default=20, help='N of table 9')
    ap.add_argument('--ab-k', type=int, default=1, help='K robots per process, table 9')
    ap.add_argument('--ab-case', default='s3_bimodal', help='scenario of table 9')
    ap.add_argument('--ab-mode', choices=['lockstep', 'realtime'], default='lockstep',
                    help='timing mode of table 9')
    ap.add_argument('--ab-duration', type=float, default=6.0, help='sim seconds, table 9')
    ap.add_argument('--ab-domain-b', type=int, default=None,
                    help="ROS_DOMAIN_ID of the B runs of table 9 (default: the bench's + 1)")
    ap.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                    help='override a scenario field in every ROS run of tables 5, 7 and 9, e.g. '
                         '--set authentication=off')
    return ap


def tables(only: set[int]) -> list[int]:
    """The tables to measure, in order: 4 (the ceiling) before 5 and 7, whose shares are of
    it, measured in the same bench.
    """
    if only & {5, 7}:
        only = only | {4}
    return [t for t in (1, 2, 3, 4, 7, 5, 6, 9) if t in only]


def measure(args: argparse.Namespace, out: Path, table: int, domain: int,
            state: dict[str, Any]) -> str:
    """Measure one table (``state`` carries table 4's ceiling to 5 and 7)."""
    from coverage_sim.tools import bench_system as system
    if table == 1:
        return table_agent_step(out, args.repeats)
    if table == 2:
        return table_accuracy(out, args.repeats)
    if table == 3:
        return table_swarm(out, args.repeats)
    if table == 4:
        text, state['ceiling'], state['cost_us'] = system.table_transport(
            out, args.transport_n, [float(r) for r in args.transport_rates.split(',')],
            args.transport_seconds, domain)
        return text
    if table == 7:
        sizes = [(int(a), int(b)) for a, b in (x.split(':') for x in args.rt_sizes.split(','))]
        return system.table_realtime(out, sizes, args.rt_duration, args.rt_seeds, domain,
                                     state.get('ceiling', 0.0), args.rt_case)
    if table == 5:
        text, rows = system.table_system(out, [int(x) for x in args.sizes.split(',')],
                                         [int(x) for x in args.container.split(',')],
                                         args.duration, domain, state.get('ceiling', 0.0),
                                         args.single_max)
        if rows:
            text += '\n' + system.table_cost_model(out, rows, state.get('cost_us', 0.0))
        return text
    if table == 9:
        from coverage_sim.tools.bench_ab import table_ab
        return table_ab(out, args.ab_case, args.ab_n, args.ab_k, args.ab_duration, args.ab_mode,
                        args.ab_pairs, args.ab, (domain, domain + 1 if args.ab_domain_b is None
                                                 else args.ab_domain_b))
    return table_peer(out, args.repeats, [int(x) for x in args.peer_sizes.split(',')],
                      args.peer_check, args.peer_threads)


NAMES = {1: 'agent_step', 2: 'accuracy', 3: 'swarm_step', 4: 'transport', 5: 'system',
         6: 'peer', 7: 'realtime', 9: 'ab'}


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``coverage bench``."""
    argv = sys.argv[2:] if argv is None else argv
    args = parser().parse_args(argv)
    from coverage_sim.tools import bench_system
    bench_system.OVERRIDES[:] = args.set
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for stale in (TABLES_FILE, META_FILE):
        (out / stale).unlink(missing_ok=True)
    domain = int(os.environ.get('ROS_DOMAIN_ID', os.getpid() % 100 + 1))
    write_meta(out, command=' '.join(['coverage bench', *argv]),
               started=time.strftime('%Y-%m-%d %H:%M'), cores=os.cpu_count(),
               capacity_start=capacity_line('start'))
    print(f'[coverage bench] {meta_of(out)["capacity_start"]}', end='', flush=True)
    state: dict[str, Any] = {}
    for table in tables({int(x) for x in args.only.split(',')}):
        try:
            measure(args, out, table, domain, state)
        except Exception as exc:  # noqa: BLE001 - one table's failure ends only that table
            reason = f'{type(exc).__name__}: {exc}'
            (out / f'{NAMES[table]}.failed.txt').write_text(reason + '\n')
            register(out, NAMES[table], '', failed=reason)
            print(f'[coverage bench] table {NAMES[table]} failed: {reason}', file=sys.stderr)
    write_meta(out, capacity_end=capacity_line('end'))
    print(f'[coverage bench] {meta_of(out)["capacity_end"]}', end='', flush=True)
    (out / 'bench.md').write_text(render(out))
    print(f'[coverage bench] tables in {out}', flush=True)
    if args.report:
        data = write_report(out, Path(args.report))
        print(f'[coverage bench] report {args.report}, its data in {data}', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
