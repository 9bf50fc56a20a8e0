"""Training speed side by side: our recipe, JaxMARL's IPPO Overcooked baseline, and a Pommerman population.

    python benchmarks/training_speed.py --jaxmarl-src ~/JaxMARL          # every row, full configs
    python benchmarks/training_speed.py --only ours --max-frames 512000  # our rows only, cut short
    python benchmarks/training_speed.py --ours "default=" --ours "none=method=none" --ours "pop4=population=4"

Every row is a fresh process started by this script and timed from its start (interpreter, imports, setup and any
compilation included). Rows:

- ours: ``python recipes/mappo_p2r.py run_dir=<tmp> OVERRIDES`` on Overcooked Cramped Room; its CSV logs give, per
  iteration, ``time/elapsed_s`` (seconds since the training loop started) and ``train/frames``. The loop's start
  after the process start (``startup s``) is the smallest difference, over the rows, between the moment a row of
  ``time/elapsed_s`` reached the disk (the file's mtime, polled) and its value; ``--max-frames`` stops the process
  with SIGINT once its logs reach that many frames.
- JaxMARL: ``baselines/IPPO/ippo_ff_overcooked.py`` from a checkout (``--jaxmarl-src``), unmodified, at its own
  config (16 envs x 128 steps per update, 4 epochs, 4 minibatches, 5M steps), layout cramped_room, in the side
  virtual environment benchmarks/.jaxmarl_venv (jax[cpu], jaxmarl[algs]==0.2.0), created on first use; see
  benchmarks/_jaxmarl_ippo.py for how compile time and per-update timestamps are taken.
- pommerman: ``python recipes/mappo_p2r.py env=pommerman population=10 ...``, stopped after a few iterations; only
  its frames/s is compared.

The sparse return is the same in both Overcooked implementations: 20 per soup served in a 400-step episode, the
team's (ours: ``train/sparse_return``, the mean over the episodes that ended in an iteration; JaxMARL:
``returned_episode_returns``, the last finished episode's return averaged over envs and agents for each update, so
it lags by up to an episode).

Preliminary, on the shared 2-core Xeon with other work running (load average 4.3 at the start, 7.5 at the end):
JaxMARL at its full config, pinned to core 0, 13,744 frames/s, compile 20.7 s (startup 37.4 s), sparse >= 200 first
at 860,160 frames, 86.2 s from the process start, 404.9 s in all, final 239.9. On a quiet machine the anchor note
measured 25-27.6k frames/s and 42-50 s to >= 200.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BENCH = Path(__file__).resolve().parent
RECIPE = ROOT / "recipes" / "mappo_p2r.py"
JAXMARL_VENV = BENCH / ".jaxmarl_venv"
JAXMARL_PACKAGES = ["jax[cpu]", "jaxmarl[algs]==0.2.0"]  # the newest jax worked with jaxmarl 0.2.0; nothing pinned
JAXMARL_CLONE = "git clone https://github.com/FLAIROx/JaxMARL"
DEFAULT_OURS = ["default=", "none=method=none"]
# Population 10 needs num_envs a multiple of 10; 200 envs x 100 steps = 20,000 frames per iteration.
DEFAULT_POMMERMAN = "env=pommerman population=10"  # the recipe's Pommerman defaults (what the suite runs)
ROWS = ("ours", "jaxmarl", "pommerman")
SCALARS = Path("logs") / "scalars"


@dataclass
class Run:
    """One process's measured figures; seconds are from the process's start."""

    startup_s: float | None = None  # process start -> first iteration/update begins (JaxMARL: compile included)
    compile_s: float | None = None
    steady_fps: float | None = None  # frames / wall time over the iterations after the first
    frames_to_target: int | None = None
    wall_to_target: float | None = None
    total_wall_s: float | None = None
    final_return: float | None = None  # mean sparse return over the last tenth of the logged iterations
    frames: int | None = None
    error: str | None = None
    notes: list[str] = field(default_factory=list)


@dataclass
class Row:
    implementation: str
    config: str
    cores: str
    runs: list[Run] = field(default_factory=list)


# ----- helpers ------------------------------------------------------------------------------------------------------
def parse_cores(spec: str) -> set[int]:
    """'0', '0-1', '0,2-3' -> a CPU set, checked against the CPUs this process may use."""
    cpus: set[int] = set()
    for part in spec.split(","):
        lo, _, hi = part.strip().partition("-")
        try:
            cpus.update(range(int(lo), int(hi or lo) + 1))
        except ValueError:
            raise SystemExit(f"--cores: {spec!r} is not a CPU list like 0 or 0-1 or 0,2") from None
    allowed = os.sched_getaffinity(0)
    if not cpus or not cpus <= allowed:
        raise SystemExit(f"--cores: {spec!r} names CPUs outside those available here ({format_cores(allowed)})")
    return cpus


def format_cores(cpus) -> str:
    cpus = sorted(cpus)
    parts, start = [], None
    for i, c in enumerate(cpus):
        if start is None:
            start = c
        if i + 1 == len(cpus) or cpus[i + 1] != c + 1:
            parts.append(str(start) if start == c else f"{start}-{c}")
            start = None
    return ",".join(parts)


def read_scalar(run_dir: Path, name: str) -> dict[int, float]:
    path = run_dir / SCALARS / f"{name}.csv"
    if not path.exists():
        return {}
    out = {}
    for line in path.read_text().splitlines():
        step, _, value = line.partition(",")
        if value:
            out[int(float(step))] = float(value)
    return out


def tail_mean(values: list[float]) -> float | None:
    """The mean over the last tenth (at least one value), as the recipe's summary.json reports final_sparse_return."""
    if not values:
        return None
    tail = values[-max(1, len(values) // 10):]
    return sum(tail) / len(tail)


def error_text(stderr: str, limit: int = 400) -> str:
    """The lines of a failed run's stderr that say why: a ``config error:`` line, else the last few lines (hydra's
    override errors span several), without progress bars and hydra's stack-trace hint."""
    lines = [ln.strip() for ln in stderr.replace("\r", "\n").splitlines()]
    lines = [ln for ln in lines if ln and not ln.startswith("iterations:") and "HYDRA_FULL_ERROR" not in ln]
    chosen = [ln for ln in lines if ln.startswith("config error:")] or lines[-5:]
    text = " / ".join(chosen) or "no message"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def pin(cpus: set[int] | None):
    return (lambda: os.sched_setaffinity(0, cpus)) if cpus else None


def machine() -> dict:
    model = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": model, "cores": os.cpu_count(), "available": format_cores(os.sched_getaffinity(0))}


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


# ----- our recipe ---------------------------------------------------------------------------------------------------
def run_recipe(overrides: list[str], cpus, workdir: Path, target: float | None, max_frames: int | None = None,
               max_iterations: int | None = None) -> Run:
    """One ``recipes/mappo_p2r.py`` process, stopped early (SIGINT, as Ctrl-C) once its logs reach ``max_frames``
    frames or ``max_iterations`` iterations. ``target=None``: no sparse-return figures (Pommerman's score is
    another scale)."""
    run_dir = Path(tempfile.mkdtemp(prefix="run-", dir=workdir))
    shutil.rmtree(run_dir)  # the recipe refuses a run_dir that holds a run; an empty one is fine, none is simplest
    elapsed_csv = run_dir / SCALARS / "time" / "elapsed_s.csv"
    frames_csv = run_dir / SCALARS / "train" / "frames.csv"
    log = (workdir / f"{run_dir.name}.stderr").open("w+")
    cmd = [sys.executable, str(RECIPE), f"run_dir={run_dir}", *overrides]
    t0_wall, t0 = time.time(), time.monotonic()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=log, preexec_fn=pin(cpus))
    offset, stopped, seen = None, None, -1
    while proc.poll() is None:
        time.sleep(0.2)
        if elapsed_csv.exists() and elapsed_csv.stat().st_size != seen:
            # mtime = when the newest row was written, read around the contents so that both describe one write;
            # a row reaches the disk a little after its elapsed_s was taken (after its checkpoint, say), so the
            # smallest offset over the rows is the closest bound on the start of the training loop
            before = elapsed_csv.stat()
            rows = elapsed_csv.read_text().splitlines()
            after = elapsed_csv.stat()
            if rows and before.st_size == after.st_size == len("\n".join(rows)) + 1:
                seen = after.st_size
                estimate = after.st_mtime - t0_wall - float(rows[-1].split(",")[1])
                offset = estimate if offset is None else min(offset, estimate)
        if stopped is None and (max_frames or max_iterations) and frames_csv.exists():
            rows = frames_csv.read_text().splitlines()
            last = float(rows[-1].split(",")[1]) if rows else 0
            if (max_frames and last >= max_frames) or (max_iterations and len(rows) >= max_iterations):
                stopped = time.monotonic() - t0
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(30)
                except subprocess.TimeoutExpired:
                    proc.kill()
    total = time.monotonic() - t0 if stopped is None else stopped
    log.seek(0)
    stderr = log.read()
    log.close()
    run = Run(total_wall_s=total)
    if proc.returncode != 0 and stopped is None:
        run.error = f"exit {proc.returncode}: {error_text(stderr)}"
        return run
    elapsed = read_scalar(run_dir, "time/elapsed_s")
    frames = read_scalar(run_dir, "train/frames")
    sparse = read_scalar(run_dir, "train/sparse_return")
    steps = sorted(set(elapsed) & set(frames))
    if not steps:
        run.error = f"no iteration logged in {total:.0f} s: {error_text(stderr)}"
        return run
    if offset is None:  # the first row was missed (a run of one quick iteration): its end is the best bound
        offset = total - elapsed[steps[-1]]
        run.notes.append("start offset bounded by the process end")
    first, last = steps[0], steps[-1]
    run.startup_s = offset  # elapsed_s counts from the training loop's start: the offset is the setup time
    run.frames = int(frames[last])
    if last > first:
        run.steady_fps = (frames[last] - frames[first]) / (elapsed[last] - elapsed[first])
    else:
        run.notes.append("one iteration: no steady rate")
    if target is not None:
        hit = next((s for s in sorted(sparse) if sparse[s] >= target and s in elapsed), None)
        if hit is not None:
            run.frames_to_target = int(frames[hit])
            run.wall_to_target = offset + elapsed[hit]
        elif sparse:
            run.notes.append(f"never reached {target:g} (best {max(sparse.values()):.1f})")
        run.final_return = tail_mean([sparse[s] for s in sorted(sparse)])
    if stopped is not None:
        run.notes.append(f"stopped at {run.frames:,} frames")
    return run


# ----- JaxMARL ------------------------------------------------------------------------------------------------------
def ensure_jaxmarl_venv(venv: Path) -> Path:
    python = venv / "bin" / "python"
    probe = [str(python), "-c", "import jax, jaxmarl, distrax, flax, optax, hydra, wandb, matplotlib"]
    if python.exists() and subprocess.run(probe, capture_output=True).returncode == 0:
        return python
    print(f"creating {venv} with {' '.join(JAXMARL_PACKAGES)} (a few minutes, ~1.2 GB) ...", file=sys.stderr,
          flush=True)
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    subprocess.run([str(python), "-m", "pip", "install", "-q", *JAXMARL_PACKAGES], check=True)
    check = subprocess.run(probe, capture_output=True, text=True)  # jaxmarl prints on import: keep stdout clean
    if check.returncode != 0:
        raise subprocess.CalledProcessError(check.returncode, probe, stderr=check.stderr)
    return python


def run_jaxmarl(src: Path, venv: Path, sets: list[str], cpus, workdir: Path, target: float) -> Run:
    script = src / "baselines" / "IPPO" / "ippo_ff_overcooked.py"
    if not script.is_file():  # before building a 1.2 GB venv for nothing
        return Run(error=f"{script} not found: --jaxmarl-src must be a JaxMARL checkout ({JAXMARL_CLONE})")
    try:
        python = ensure_jaxmarl_venv(venv)
    except subprocess.CalledProcessError as err:
        return Run(error=f"could not build the JaxMARL venv {venv}: {err} {error_text(err.stderr or '')}")
    cmd = [str(python), str(BENCH / "_jaxmarl_ippo.py"), "--src", str(src), "--layout", "cramped_room"]
    if sets:
        cmd += ["--set", *sets]
    t0 = time.monotonic()
    # cwd: a scratch folder, so that nothing the script writes lands in the repository and the checkout's own
    # jaxmarl/ folder cannot shadow the installed wheel
    proc = subprocess.run(cmd, cwd=workdir, capture_output=True, text=True, preexec_fn=pin(cpus))
    total = time.monotonic() - t0
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("JAXMARL_RESULT ")), None)
    if proc.returncode != 0 or line is None:
        return Run(total_wall_s=total, error=f"exit {proc.returncode}: {error_text(proc.stderr)}")
    result = json.loads(line.split(" ", 1)[1])
    ups = result["updates"]
    run = Run(total_wall_s=total, compile_s=result["compile_s"], startup_s=result["run_start"] - t0)
    if not ups:
        run.error = "no update was logged (the callback did not fire)"
        return run
    run.frames = ups[-1]["frames"]
    if len(ups) > 1:
        run.steady_fps = (ups[-1]["frames"] - ups[0]["frames"]) / (ups[-1]["t"] - ups[0]["t"])
    hit = next((u for u in ups if u["sparse_return"] >= target), None)
    if hit is not None:
        run.frames_to_target, run.wall_to_target = hit["frames"], hit["t"] - t0
    run.final_return = tail_mean([u["sparse_return"] for u in ups])
    if hit is None:
        run.notes.append(f"never reached {target:g} (best {max(u['sparse_return'] for u in ups):.1f})")
    v = result["versions"]
    run.notes.append(f"jax {v['jax']}, jaxmarl {v['jaxmarl']}")
    return run


def jaxmarl_config(src: Path | None, sets: list[str]) -> str:
    """The baseline's config as the runner will read it (its yaml plus ``--jaxmarl-set``), in a few words."""
    name = "ippo_ff_overcooked.yaml"
    path = src / "baselines" / "IPPO" / "config" / name if src is not None else None
    if path is None or not path.is_file():
        return f"{name} (not found), cramped_room"
    from omegaconf import OmegaConf  # hydra's, in this project's environment

    try:
        c = OmegaConf.merge(OmegaConf.load(path), OmegaConf.from_dotlist(sets))
        text = (f"{name}: {c.NUM_ENVS} envs x {c.NUM_STEPS} steps, {c.UPDATE_EPOCHS} epochs x {c.NUM_MINIBATCHES} "
                f"minibatches, lr {c.LR:g}, {float(c.TOTAL_TIMESTEPS) / 1e6:g}M steps, cramped_room")
    except Exception as err:  # an unreadable yaml fails the run itself, with the runner's message
        text = f"{name} (unreadable: {type(err).__name__}), cramped_room"
    if sets:
        text += " (with " + " ".join(sets) + ")"
    commit = subprocess.run(["git", "-C", str(src), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    if (src / ".git").exists() and commit.returncode == 0:  # not the commit of a repository the folder sits in
        text += f", JaxMARL {commit.stdout.strip()}"
    return text


# ----- the table ----------------------------------------------------------------------------------------------------
def median_of(runs: list[Run], attr: str):
    values = [getattr(r, attr) for r in runs if getattr(r, attr) is not None]
    return statistics.median(values) if values else None


def cell(runs: list[Run], attr: str, fmt: str) -> str:
    values = [getattr(r, attr) for r in runs if getattr(r, attr) is not None]
    if not values:
        return "—"
    text = format(statistics.median(values), fmt)
    if len(values) > 1:
        text += f" ({format(min(values), fmt)}–{format(max(values), fmt)})"
    if len(values) < len(runs):
        text += f" [{len(values)}/{len(runs)}]"
    return text


def table(rows: list[Row], target: float) -> str:
    t = f"{target:g}"
    head = ["implementation", "config", "cores", "runs", "startup s", "compile s", "steady frames/s",
            f"frames to ≥{t}", f"wall s to ≥{t}", "total wall s", "final sparse return", "note"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        notes = []
        for i, r in enumerate(row.runs):
            tag = f"run {i + 1}: " if len(row.runs) > 1 else ""
            for n in ([f"error: {r.error}"] if r.error else []) + r.notes:
                notes.append(tag + n)
        cells = [row.implementation, row.config, row.cores, str(len(row.runs)),
                 cell(row.runs, "startup_s", ".1f"), cell(row.runs, "compile_s", ".1f"),
                 cell(row.runs, "steady_fps", ",.0f"),
                 cell(row.runs, "frames_to_target", ","), cell(row.runs, "wall_to_target", ".1f"),
                 cell(row.runs, "total_wall_s", ".1f"),
                 cell(row.runs, "final_return", ".1f"),
                 "; ".join(dict.fromkeys(notes)).replace("|", "\\|")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def ratios(rows: list[Row], target: float) -> list[str]:
    ref = next((r for r in rows if r.implementation.startswith("JaxMARL")), None)
    if ref is None or median_of(ref.runs, "steady_fps") is None:
        return []
    out = []
    for row in rows:
        if not row.implementation.startswith("ours (overcooked"):
            continue
        parts = []
        for attr, label in (("steady_fps", "steady frames/s"), ("wall_to_target", f"wall s to ≥{target:g}"),
                            ("frames_to_target", f"frames to ≥{target:g}")):
            a, b = median_of(row.runs, attr), median_of(ref.runs, attr)
            parts.append(f"{label} {a / b:.2f}x" if a is not None and b else f"{label} —")
        out.append(f"- {row.config}: " + ", ".join(parts))
    return out


# ----- main ---------------------------------------------------------------------------------------------------------
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ours", action="append", metavar='"NAME=OVERRIDE ..."',
                        help="one of our rows: a name, '=', then recipe overrides (repeatable; default: "
                             + " and ".join(repr(o) for o in DEFAULT_OURS) + ")")
    parser.add_argument("--ours-override", nargs="+", default=[], metavar="OVERRIDE",
                        help="recipe overrides added to every one of our Overcooked rows (e.g. frames=...)")
    parser.add_argument("--max-frames", type=int, help="stop each of our Overcooked runs once it logs this many frames")
    parser.add_argument("--jaxmarl-src", type=Path, help="a JaxMARL checkout (" + JAXMARL_CLONE + ")")
    parser.add_argument("--jaxmarl-venv", type=Path, default=JAXMARL_VENV,
                        help="the side virtual environment for JaxMARL (created on first use; default %(default)s)")
    parser.add_argument("--jaxmarl-set", nargs="+", default=[], metavar="KEY=VALUE",
                        help="override the baseline's config (for a quick check only: TOTAL_TIMESTEPS also sets "
                             "the learning-rate anneal, so a shortened run learns differently)")
    parser.add_argument("--pommerman", default=DEFAULT_POMMERMAN, metavar='"OVERRIDE ..."',
                        help="the Pommerman row's recipe overrides (default: %(default)s)")
    parser.add_argument("--pommerman-iterations", type=int, default=4,
                        help="iterations of the Pommerman run; frames/s is over those after the first")
    parser.add_argument("--cores", action="append", default=[], metavar="ROW=CPUS",
                        help="pin a row's process (ours, jaxmarl, pommerman) to CPUs, e.g. jaxmarl=0 ours=0-1; "
                             "default: jaxmarl=0 (the fastest per the anchor note), the rest unpinned")
    parser.add_argument("--repeats", type=int, default=1, help="runs per row; the table shows medians (min–max)")
    parser.add_argument("--only", nargs="+", choices=ROWS, default=list(ROWS), help="rows to run")
    parser.add_argument("--target", type=float, default=200.0, help="the sparse return counted as reached")
    parser.add_argument("--keep", type=Path, help="keep the run directories and logs under this folder")
    args = parser.parse_args()
    if args.repeats < 1 or args.pommerman_iterations < 2:
        parser.error("--repeats must be >= 1 and --pommerman-iterations >= 2")

    cores = {"jaxmarl": {0}} if 0 in os.sched_getaffinity(0) else {}
    for item in args.cores:
        name, sep, spec = item.partition("=")
        if not sep or name not in ROWS:
            parser.error(f"--cores {item!r}: expected ROW=CPUS with ROW one of {', '.join(ROWS)}")
        cores[name] = parse_cores(spec)
    everything = format_cores(os.sched_getaffinity(0))

    def cores_text(name):
        return f"{format_cores(cores[name])} (pinned)" if name in cores else f"{everything} (unpinned)"

    ours = []
    for item in args.ours or DEFAULT_OURS:
        name, sep, overrides = item.partition("=")
        if not sep or not name:
            parser.error(f"--ours {item!r}: expected NAME=OVERRIDES, e.g. 'none=method=none' or 'default='")
        ours.append((name, shlex.split(overrides) + args.ours_override))

    rows: list[Row] = []
    jobs = []  # (row, function returning one Run)
    if args.keep:
        args.keep.mkdir(parents=True, exist_ok=True)
    workdir = Path(args.keep or tempfile.mkdtemp(prefix="training-speed-"))
    if "jaxmarl" in args.only:
        row = Row("JaxMARL IPPO (overcooked)", jaxmarl_config(args.jaxmarl_src, args.jaxmarl_set), cores_text("jaxmarl"))
        rows.append(row)
        if args.jaxmarl_src is None:
            row.runs.append(Run(error=f"no JaxMARL checkout given: {JAXMARL_CLONE} and pass --jaxmarl-src <dir> "
                                      "(its baselines/ are not in the jaxmarl wheel)"))
        else:
            jobs.append((row, lambda: run_jaxmarl(args.jaxmarl_src.resolve(), args.jaxmarl_venv.resolve(),
                                                  args.jaxmarl_set, cores.get("jaxmarl"), workdir, args.target)))
    if "ours" in args.only:
        for name, overrides in ours:
            text = f"{name}: " + (" ".join(overrides) or "recipe defaults")
            row = Row("ours (overcooked)", text, cores_text("ours"))
            rows.append(row)
            jobs.append((row, lambda o=overrides: run_recipe(o, cores.get("ours"), workdir, args.target,
                                                             max_frames=args.max_frames)))
    if "pommerman" in args.only:
        overrides = shlex.split(args.pommerman)
        row = Row("ours (pommerman)", " ".join(overrides) + f" ({args.pommerman_iterations} iterations)",
                  cores_text("pommerman"))
        rows.append(row)
        jobs.append((row, lambda: run_recipe(overrides, cores.get("pommerman"), workdir, None,
                                             max_iterations=args.pommerman_iterations)))

    info, load_start = machine(), load()
    try:
        for repeat in range(args.repeats):  # rounds of every row, so that a change in load hits each row alike
            for row, job in jobs:
                print(f"[{repeat + 1}/{args.repeats}] {row.implementation}: {row.config} ...", file=sys.stderr,
                      flush=True)
                row.runs.append(job())
    finally:
        if not args.keep:
            shutil.rmtree(workdir, ignore_errors=True)
    print(f"machine: {info['cpu']}, {info['cores']} cores (available here: {info['available']}); "
          f"load average (1, 5, 15 min) at start {load_start}, at end {load()}")
    print()
    print(table(rows, args.target))
    lines = ratios(rows, args.target)
    if lines:
        print()
        print("ours / JaxMARL, medians of this invocation:")
        print("\n".join(lines))
    elif "jaxmarl" in args.only and "ours" in args.only:
        print()
        print("no ratios: the JaxMARL row gave no figures in this invocation (see its note)")


if __name__ == "__main__":
    main()
