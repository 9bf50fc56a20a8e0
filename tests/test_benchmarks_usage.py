"""Every benchmark starts and prints its usage (the benchmarks themselves run outside CI: they are long)."""
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCHMARKS = sorted(p.name for p in (ROOT / "benchmarks").glob("*.py") if not p.name.startswith("_"))


def test_there_are_benchmarks():
    assert {"env_speed.py", "pipeline_profile.py", "training_speed.py", "suite.py"} <= set(BENCHMARKS)


@pytest.mark.parametrize("name", BENCHMARKS)
def test_benchmark_prints_its_usage(name):
    proc = subprocess.run([sys.executable, f"benchmarks/{name}", "--help"], cwd=ROOT, capture_output=True,
                          text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.startswith("usage:"), proc.stdout[:500]


def test_pipeline_profile_puts_a_methods_components_beside_nones_in_one_run():
    """Part 2 of ``pipeline_profile.py``: the first method's components, and none's beside them when none is among
    the methods, with each row's difference (what the method adds); rows only one of them has are marked."""
    proc = subprocess.run([sys.executable, "benchmarks/pipeline_profile.py", "--methods", "liam", "none",
                           "--iterations", "1", "--repeats", "1", "num_envs=4"],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = proc.stdout
    assert re.search(r"^\| liam \|.*\| [\d.]+x \|$", out, re.M) and re.search(r"^\| none \|.*\| 1\.00x \|$", out, re.M), out
    assert "components of one iteration, method liam, median of 1, beside none's" in out
    rows = {m.group(1): line for line in out.splitlines() if (m := re.match(r"^\s*(.+?)\s{2,}-?[\d.]+ s ", line))}
    for name in ("env step (random actions)", "PPO 4 epochs x 4 minibatches", "inside: env step_and_maybe_reset"):
        assert re.search(r"none +[\d.]+ s +liam - none +[+-][\d.]+ s$", rows[name]), rows[name]
    for name in ("inside: LIAMOnlineEncoder", "inside: StepStream", "representation update (alone, one due)"):
        assert rows[name].endswith("none        -"), rows[name]
