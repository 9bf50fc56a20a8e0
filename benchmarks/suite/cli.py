"""The suite's command line and ``run_suite``, its Python entry point (the tests call it)."""
from __future__ import annotations

import argparse
import contextlib
import shlex
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from benchmarks.suite import grid
from benchmarks.suite.backends import BACKENDS, Job, run_jobs, session
from benchmarks.suite.grid import SCALES, Cell, make_cell
from benchmarks.suite.plan import PRODUCTS, Match, parse_only, product_cells, product_matches
from benchmarks.suite.store import Store

USAGE = """Runs the paper's comparison grid (methods x envs + P2R's ablations) and writes Table 1, Figs. 4-10,
the SimpleAgent yardstick and REPORT.md under benchmarks/results/suite-<scale>/.

  python benchmarks/suite.py --scale smoke                      # every product from tiny cells (~minutes)
  python benchmarks/suite.py --scale quick --jobs 2             # three envs, every method and ablation
  python benchmarks/suite.py --scale full --only fig4 cramped_room
  python benchmarks/suite.py --scale paper --backend ray --ray-address auto

Finished cells are skipped, interrupted ones resumed from their checkpoint (kill it at any moment and run it
again); a cell that failed is retried on the next invocation.
"""


@dataclass
class Outcome:
    """What one invocation did (for the tests and the exit status)."""

    cells_run: list[str] = field(default_factory=list)
    matches_run: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    unavailable: list[str] = field(default_factory=list)
    products: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.failed


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="benchmarks/suite.py", description=USAGE,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scale", required=True, choices=tuple(SCALES), help="grid size and training length")
    parser.add_argument("--only", nargs="+", default=[], metavar="NAME",
                        help=f"products ({', '.join(PRODUCTS)}), envs or variants to run (commas or spaces)")
    parser.add_argument("--jobs", type=int, default=1, help="cells at a time (local worker processes; with ray and "
                        "no address, the CPUs of the embedded instance)")
    parser.add_argument("--backend", choices=BACKENDS, default="local")
    parser.add_argument("--ray-address", default=None, help="a Ray cluster to join (e.g. auto, ray://host:10001); "
                        "none: an embedded local instance")
    parser.add_argument("--results", type=Path, default=None, help="results root (default benchmarks/results)")
    parser.add_argument("--dry-run", action="store_true", help="print the plan and its estimated cost, run nothing")
    parser.add_argument("--report-only", action="store_true", help="redraw the products from what is finished")
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error(f"--jobs must be >= 1, got {args.jobs}")
    if args.ray_address and args.backend != "ray":
        parser.error("--ray-address needs --backend ray")
    return args


def estimate_s(cell: Cell, scale) -> float:
    """Seconds for a cell from the measured per-iteration cost (scaled by its frames per iteration)."""
    family = cell.family
    measured_frames = grid.MEASURED_FRAMES_PER_ITERATION[family]
    per_iteration = grid.SECONDS_PER_ITERATION[family].get(cell.method, max(grid.SECONDS_PER_ITERATION[family].values()))
    frames = cell.config["num_envs"] * cell.config["steps_per_batch"]
    scale_factor = frames / measured_frames * cell.config["population"] / 10
    return cell.iterations * per_iteration * max(scale_factor, 0.02) + grid.CELL_OVERHEAD_S[family] * min(1.0, scale_factor * 10)


def match_games(match: Match) -> int:
    left = match.left.config["population"]
    right = 1 if match.right is None else match.right.config["population"]
    warm = any(c.method in grid.TABLE_METHODS for c in match.cells())
    return left * right * (match.games_per_pairing + (match.warmup_games_per_pairing if warm else 0))


def print_plan(scale, cells, done, matches, matches_done, jobs, unavailable, out=None) -> None:
    out = out or sys.stdout
    todo = [c for c in cells if c.id not in done and c.method not in unavailable]
    core_s = sum(estimate_s(c, scale) for c in todo)
    match_todo = [m for m in matches if m.id not in matches_done]
    match_s = sum(match_games(m) for m in match_todo) * grid.SECONDS_PER_MATCH_GAME
    print(f"suite scale {scale.name}: {len(cells)} cells ({len(cells) - len(todo)} done or unavailable, {len(todo)} "
          f"to run), {len(matches)} matches known so far ({len(match_todo)} to play)", file=out)
    for family, its in scale.iterations.items():
        cell = next((c for c in cells if c.family == family), None)
        if cell is not None:
            per = cell.config["num_envs"] * cell.config["steps_per_batch"]
            print(f"  {family}: {its} iterations of {cell.config['num_envs']} envs x {cell.config['steps_per_batch']} "
                  f"steps = {cell.config['frames']:,} frames per cell ({per:,} per iteration)", file=out)
    if unavailable:
        print(f"  not registered in torchrl_p2r.methods (skipped): {', '.join(sorted(unavailable))}", file=out)
    total = core_s + match_s
    print(f"estimated cost of what remains: {total / 3600:.2f} core-hours (cells {core_s / 3600:.2f}, matches "
          f"{match_s / 3600:.2f}); about {total / jobs / 3600:.2f} h wall with --jobs {jobs} on this kind of "
          "machine (grid.SECONDS_PER_ITERATION)", file=out, flush=True)


def run_suite(scale_name: str, only=(), jobs: int = 1, backend: str = "local", ray_address: str | None = None,
              results: Path | None = None, dry_run: bool = False, report_only: bool = False,
              invocation: str | None = None) -> Outcome:
    """One invocation of the suite on a scale's store (held for the invocation; a dry run only reads)."""
    store = Store.for_scale(SCALES[scale_name].name, results)
    with contextlib.nullcontext() if dry_run else store.locked():
        return _run_suite(scale_name, only, jobs, backend, ray_address, results, dry_run, report_only, invocation)


def _run_suite(scale_name: str, only, jobs: int, backend: str, ray_address: str | None, results: Path | None,
               dry_run: bool, report_only: bool, invocation: str | None) -> Outcome:
    from benchmarks.suite.products import Results, make_all
    from benchmarks.suite.report import write_report

    scale = SCALES[scale_name]
    selection = parse_only(only, scale)
    store = Store.for_scale(scale.name, results)
    store.ensure()
    outcome = Outcome()
    registered = grid.registered_methods()
    # the whole grid (products read every finished cell); the selection decides what runs
    everything = {(e, v): make_cell(scale, e, v) for e in scale.envs for v in scale.variants}
    wanted = sorted({key for p in selection.products for key in product_cells(p, selection.envs, selection.variants)},
                    key=lambda k: (scale.envs.index(k[0]), scale.variants.index(k[1])))
    cells = [everything[k] for k in wanted]
    unavailable = {c.method for c in cells if c.method not in registered}
    outcome.unavailable = sorted(f"{c.variant} on {c.env}" for c in cells if c.method in unavailable)
    usable = [c for c in cells if c.method not in unavailable]

    def planned_matches(available: dict) -> list[Match]:
        seen = {}
        for product in selection.products:
            pc = {k: available[k] for k in product_cells(product, selection.envs, selection.variants) if k in available}
            for m in product_matches(product, scale, pc):
                seen[m.id] = m
        return list(seen.values())

    all_matches = planned_matches({(c.env, c.variant): c for c in usable})
    if not dry_run:
        adopted = store.adopt(usable, all_matches)
        if adopted:
            print(f"adopted {len(adopted)} finished cell(s)/match(es) of the same configs from "
                  f"{', '.join(s.root.name for s in store.siblings())}", flush=True)
    done_ids = {c.id for c in usable if store.cell_done(c)}
    print_plan(scale, cells, done_ids, all_matches, {m.id for m in all_matches if store.match_done(m)}, jobs,
               unavailable)
    if dry_run:
        return outcome

    def on_result(job: Job, result, error) -> None:
        if error is None:
            store.clear_failure(job.id)
            wall = result.get("wall_s", 0.0)
            print(f"  {job.kind} {job.id}: done ({wall:.0f} s)", flush=True)
        else:
            store.record_failure(job.id, job.kind, error)
            outcome.failed.append(job.id)
            print(f"  {job.kind} {job.id}: FAILED: {error}", flush=True)

    if not report_only:
        # a pending match needs its cells' snapshots: a finished cell whose run directory is gone runs again
        pending_matches = [m for m in all_matches if not store.match_done(m)]
        retrain = {c.id for m in pending_matches for c in m.cells()
                   if c.id in done_ids and not (store.run_dir(c.id) / "snapshots").is_dir()}
        todo = [c for c in usable if c.id not in done_ids or c.id in retrain]
        todo.sort(key=lambda c: -estimate_s(c, scale))  # the longest first: the jobs end closer together
        started = time.perf_counter()
        with session(backend, jobs, ray_address) if todo or pending_matches else contextlib.nullcontext():
            if todo:
                print(f"running {len(todo)} cell(s) on {backend} with {jobs} job(s)", flush=True)
            run_jobs([Job(c.id, "cell", cell_job(store, c)) for c in todo], backend, jobs, on_result, ray_address)
            outcome.cells_run = [c.id for c in todo if c.id not in outcome.failed]
            finished = {(c.env, c.variant): c for c in usable if store.cell_done(c)}
            matches = [m for m in planned_matches(finished) if not store.match_done(m)]
            if matches:
                print(f"playing {len(matches)} match(es)", flush=True)
            run_jobs([Job(m.id, "match", m.job(store.root)) for m in matches], backend, jobs, on_result, ray_address)
            outcome.matches_run = [m.id for m in matches if m.id not in outcome.failed]
        if todo or matches:
            print(f"jobs took {time.perf_counter() - started:.0f} s", flush=True)
    results_view = Results(store, scale, everything)
    products = make_all(results_view)
    failures = [f for f in (store.failure(j) for j in [c.id for c in cells] + [m.id for m in all_matches]) if f]
    write_report(results_view, products, invocation or f"python benchmarks/suite.py --scale {scale.name}", failures,
                 outcome.unavailable)
    outcome.products = [f for p in products for f in p.files] + ["REPORT.md"]
    print(f"products and REPORT.md in {store.root}", flush=True)
    return outcome


def cell_job(store: Store, cell: Cell) -> dict:
    return {"root": str(store.root), "id": cell.id, "hash": cell.hash, "config": cell.config, "scale": cell.scale,
            "env": cell.env, "variant": cell.variant, "method": cell.method}


def main(argv=None) -> int:
    args = parse_args(argv)
    invocation = "python benchmarks/suite.py " + " ".join(shlex.quote(a) for a in (sys.argv[1:] if argv is None else argv))
    try:
        outcome = run_suite(args.scale, args.only, args.jobs, args.backend, args.ray_address, args.results,
                            args.dry_run, args.report_only, invocation)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if outcome.failed:
        print(f"{len(outcome.failed)} job(s) failed; run the same command again to retry them from their checkpoints",
              file=sys.stderr)
        return 1
    return 0
