"""The comparison suite (benchmarks/suite.py): the smoke scale end to end locally and through a local Ray instance
(the same cells either way), a second invocation runs nothing, a changed config or default is a new cell, a dead
worker fails its own job only, and the products' numbers are the cells' (recomputed here from their files, and
moved by editing a cell's logs).
"""
from __future__ import annotations

import csv
import dataclasses
import re
import json
import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.suite import grid  # noqa: E402
from benchmarks.suite.backends import Job, run_jobs  # noqa: E402
from benchmarks.suite.cli import main, run_suite  # noqa: E402
from benchmarks.suite.grid import SCALES, VARIANTS, make_cell  # noqa: E402
from benchmarks.suite.grid import METHODS  # noqa: E402
from benchmarks.suite.products import Results, curves, make_all  # noqa: E402
from benchmarks.suite.store import Store, write_json  # noqa: E402
from torchrl_p2r.experiment import wilson_interval  # noqa: E402
from torchrl_p2r.metrics import crpb  # noqa: E402

SMOKE_CELLS = 4  # P2R and PPO on cramped_room and pommerman
SMOKE_MATCHES = 4  # P2R vs PPO at both snapshots (Figs. 5, 6, 9: the final one shared), each cell vs SimpleAgent
PRODUCT_FILES = ["table1.csv", "table1.png", "fig4.csv", "fig4.png", "fig4_final.csv", "fig5.csv", "fig5.png",
                 "fig6.csv", "fig6.png", "fig7.csv", "fig7.png", "fig8.csv", "fig8.png", "fig9.csv", "fig9.png",
                 "fig10.csv", "fig10.png", "simple_agent.csv", "simple_agent.png", "REPORT.md"]


def read_rows(path: Path) -> list[dict]:
    with path.open() as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    results = tmp_path_factory.mktemp("local")
    outcome = run_suite("smoke", jobs=2, backend="local", results=results)
    return Store.for_scale("smoke", results), outcome


def test_smoke_end_to_end_locally(smoke):
    store, outcome = smoke
    assert outcome.ok and not outcome.unavailable
    assert len(outcome.cells_run) == SMOKE_CELLS and len(outcome.matches_run) == SMOKE_MATCHES
    for name in PRODUCT_FILES:
        assert (store.root / name).stat().st_size > 0, name
    report = (store.root / "REPORT.md").read_text()
    for product in ("table1", "fig4", "fig5", "fig6", "fig7", "fig8", "fig9", "fig10", "simple_agent"):
        assert f"`python benchmarks/suite.py --scale smoke --only {product}`" in report
        assert f"]({product}.png)" in report
    assert report.count("P2R >= every baseline on cramped_room") == 1
    assert "P2R wins > 50% of its decisive games against every other method on pommerman" in report
    for cell_id in outcome.cells_run:  # each cell's compact result, its wall time in the report
        compact = store.cell_dir(cell_id)
        record = json.loads((compact / "cell.json").read_text())
        assert record["status"] == "done" and record["wall_s"] > 0
        assert (compact / "config.yaml").exists() and (compact / "logs/scalars/train/frames.csv").exists()
        assert f"`{cell_id}` | done" in report
        assert not (compact / "checkpoint.pt").exists() and (store.run_dir(cell_id) / "checkpoint.pt").exists()
        if record["variant"] == "p2r":  # the HoroPCA maps' untrained panel
            assert (compact / "initial_embeddings.pt").exists() and (compact / "final_embeddings.pt").exists()
    assert (store.root / ".gitignore").read_text().startswith("runs/")


def test_a_second_invocation_runs_nothing_even_without_the_run_directories(smoke, capsys):
    store, _ = smoke
    again = run_suite("smoke", jobs=2, results=store.root.parent)
    assert again.ok and again.cells_run == [] and again.matches_run == []
    # a fresh clone holds only the committed compact results: still nothing to run
    shutil.rmtree(store.runs)
    assert main(["--scale", "smoke", "--results", str(store.root.parent)]) == 0
    assert "4 cells (4 done or unavailable, 0 to run), 4 matches known so far (0 to play)" in capsys.readouterr().out


def test_report_numbers_are_recomputed_from_the_cells(smoke):
    store, _ = smoke
    scale = SCALES["smoke"]
    p2r = make_cell(scale, "cramped_room", "p2r")
    # Fig. 4: a seed group's return is the mean of its two policies' logged returns; final: the last tenth
    logs = store.cell_dir(p2r.id) / "logs" / "scalars" / "policy"
    per_policy = [[float(r[1]) for r in csv.reader((logs / f"sparse_return_{a}.csv").open()) if r] for a in range(4)]
    groups = [np.mean([per_policy[2 * g], per_policy[2 * g + 1]], 0) for g in range(2)]
    finals = [g[-max(1, len(g) // 10):].mean() for g in groups]
    row = next(r for r in read_rows(store.root / "fig4_final.csv") if r["env"] == "cramped_room" and r["variant"] == "p2r")
    assert float(row["final_mean"]) == pytest.approx(np.mean(finals))
    assert float(row["final_std"]) == pytest.approx(np.std(finals, ddof=1))
    # Table 1: the CRPB of the chosen policies' test-episode embeddings
    record = torch.load(store.cell_dir(p2r.id) / "final_embeddings.pt", weights_only=True)
    z = record["embedding"][torch.as_tensor(record["policies_in_ratio"])]
    labels = torch.arange(z.shape[0])[:, None].expand(z.shape[:2])
    value = crpb(z.reshape(-1, z.shape[-1]).double(), labels.reshape(-1), c=p2r.config["p2r"]["curvature"])
    row = next(r for r in read_rows(store.root / "table1.csv") if r["env"] == "cramped_room" and r["mode"] == "ENS")
    assert float(row["ours"]) == pytest.approx(value)
    # Fig. 6: P2R's win rate against PPO is the match record's count over its games, with its Wilson interval
    match = next(json.loads(p.read_text()) for p in store.matches.glob("pommerman-p2r@2-vs-none@2-*.json"))
    wins, games = match["result"]["left_wins"], match["result"]["games"]
    row = next(r for r in read_rows(store.root / "fig6.csv") if r["row"] == "p2r" and r["column"] == "none")
    assert (int(row["games"]), int(row["row_wins"])) == (games, wins) and games >= 32
    assert (float(row["ci_low"]), float(row["ci_high"])) == pytest.approx(wilson_interval(wins, games))


def test_smoke_through_a_local_ray_instance_gives_the_same_cells(smoke, tmp_path):
    ray = pytest.importorskip("ray")
    store, outcome = smoke
    ray.init(num_cpus=2, include_dashboard=False)
    try:
        through_ray = run_suite("smoke", backend="ray", results=tmp_path)
    finally:
        ray.shutdown()
    assert through_ray.ok and sorted(through_ray.cells_run) == sorted(outcome.cells_run)
    other = Store.for_scale("smoke", tmp_path)
    for cell_id in outcome.cells_run:  # the runs are deterministic: Ray's cells equal the local ones
        ours, theirs = (json.loads((s.cell_dir(cell_id) / "summary.json").read_text()) for s in (store, other))
        assert ours == theirs, cell_id
    for path in store.matches.glob("*.json"):
        ours, theirs = (json.loads(p.read_text())["result"] for p in (path, other.matches / path.name))
        assert ours == theirs, path.name
    for name in PRODUCT_FILES:
        assert (other.root / name).exists()


def test_a_changed_config_or_default_is_a_new_cell(tmp_path, monkeypatch):
    scale = SCALES["smoke"]
    cell = make_cell(scale, "cramped_room", "p2r")
    assert make_cell(scale, "cramped_room", "p2r").id == cell.id  # the same config: the same cell
    changed = dataclasses.replace(scale, overrides={**scale.overrides,
                                                    "overcooked": scale.overrides["overcooked"] + ("ppo.lr=1e-4",)})
    assert make_cell(changed, "cramped_room", "p2r").id != cell.id
    assert make_cell(scale, "cramped_room", "p2r-con").id != cell.id  # the mode is part of the config
    # a recipe default changes (recipes/config/method/p2r.yaml): a new cell, though no override names it
    import torchrl_p2r.config as config

    copy = tmp_path / "config"
    shutil.copytree(config.CONFIG_DIR, copy)
    yaml = copy / "method" / "p2r.yaml"
    yaml.write_text(re.sub(r"^(\s*beta:\s*)[0-9.eE+-]+", r"\g<1>2.0", yaml.read_text(), count=1, flags=re.M))
    monkeypatch.setattr(config, "CONFIG_DIR", copy)
    assert make_cell(scale, "cramped_room", "p2r").config["p2r"]["beta"] == 2.0
    assert make_cell(scale, "cramped_room", "p2r").id != cell.id
    assert make_cell(scale, "cramped_room", "none").id == make_cell(scale, "cramped_room", "none").id


def crash(payload: dict) -> dict:
    os._exit(3)  # as a kill -9 or the OOM killer would leave it: no exception, no result


def finish(payload: dict) -> dict:
    return {"wall_s": 0.0, "value": payload["value"]}


class TestJob(Job):
    __test__ = False

    @property
    def function(self):
        return {"crash": crash, "finish": finish}[self.kind]


def test_a_dead_worker_fails_its_own_job_only():
    results = {}
    jobs = [TestJob("a", "crash", {}), TestJob("b", "finish", {"value": 7}), TestJob("c", "finish", {"value": 8})]
    run_jobs(jobs, "local", 2, lambda job, result, error: results.__setitem__(job.id, (result, error)))
    assert results["a"][0] is None and "worker process died" in results["a"][1]
    assert results["b"] == ({"wall_s": 0.0, "value": 7}, None) and results["c"][0]["value"] == 8


def fake_cell(store: Store, cell, returns: dict[int, float], embedding: torch.Tensor | None = None) -> None:
    """A finished cell's compact result written by hand: per-policy returns, constant over 10 iterations."""
    compact = store.cell_dir(cell.id)
    scalars = compact / "logs" / "scalars" / "policy"
    scalars.mkdir(parents=True)
    for a, value in returns.items():
        (scalars / f"sparse_return_{a}.csv").write_text("".join(f"{it},{value}\n" for it in range(1, 11)))
    if embedding is not None:
        record = {"embedding": embedding, "policy_id": torch.arange(embedding.shape[0])[:, None].expand(embedding.shape[:2]),
                  "policies_in_ratio": list(range(5)), "space": "poincare"}
        labels = record["policy_id"][:5].reshape(-1)
        record["cluster_ratio"] = crpb(embedding[:5].reshape(-1, embedding.shape[-1]), labels)
        torch.save(record, compact / "final_embeddings.pt")
    write_json(compact / "cell.json", {"id": cell.id, "hash": cell.hash, "status": "done"})


def clustered(spread: float, agents: int = 10, episodes: int = 10, seed: int = 0) -> torch.Tensor:
    """Ball points: one centre per agent, its episodes ``spread`` around it."""
    generator = torch.Generator().manual_seed(seed)
    centres = 0.3 * torch.nn.functional.normalize(torch.randn(agents, 1, 8, generator=generator, dtype=torch.float64), dim=-1)
    return centres + spread * torch.randn(agents, episodes, 8, generator=generator, dtype=torch.float64)


def test_claims_follow_the_cells_numbers(tmp_path):
    """Hand-written cells: the verdicts hold, fail or sit within noise as their numbers say."""
    scale = dataclasses.replace(SCALES["quick"], envs=("cramped_room", "forced_coordination"), variants=tuple(VARIANTS))
    store = Store(tmp_path / "suite-test")
    store.ensure()
    cells = {(e, v): make_cell(scale, e, v) for e in scale.envs for v in scale.variants}
    spread = {"p2r": 0.005, "p2r-dis": 0.02, "p2r-con": 0.05}  # ENS < DIS < CON on cramped_room
    for (env, variant), cell in cells.items():
        if variant == "liam":
            continue  # a missing cell is "not measured", never a verdict
        base = {"p2r": 100.0, "none": 50.0}.get(variant, 60.0) if env == "cramped_room" else 40.0
        noise = {a: base + (a % 2) * 4.0 - (a // 2) % 2 for a in range(10)}
        if env == "forced_coordination" and variant == "p2r":
            noise = {a: 10.0 + a for a in range(10)}  # below every baseline
        emb = clustered(spread[variant]) if variant in spread else None
        if env == "forced_coordination" and variant in spread:
            emb = clustered(0.02, seed=1)  # the three modes alike
        fake_cell(store, cell, noise, emb)
    claims = next(p for p in make_all(Results(store, scale, cells)) if p.name == "claims").claims
    line = {c.split(":")[0].split(" (")[0]: c for c in claims}
    assert line["P2R >= every baseline on cramped_room"].endswith("-> holds")
    assert "not measured: LIAM" in line["P2R >= every baseline on cramped_room"]
    assert line["P2R >= every baseline on forced_coordination"].endswith("-> does not hold at this scale")
    assert line["CRPB ENS < DIS < CON on cramped_room"].endswith("-> holds")
    assert line["CRPB ENS < DIS < CON on forced_coordination"].endswith("-> within noise")
    assert "cramped_room,p2r,101.6," in (store.root / "fig4_final.csv").read_text()  # groups 102, 101, 102, 101, 102
    # a cell's logs moved: the product moves with them
    csv_path = store.cell_dir(cells[("cramped_room", "p2r")].id) / "logs/scalars/policy/sparse_return_0.csv"
    csv_path.write_text("".join(f"{it},123.0\n" for it in range(1, 11)))
    curves(Results(store, scale, cells), "fig4", METHODS, "Fig. 4")
    row = next(r for r in read_rows(store.root / "fig4_final.csv") if r["env"] == "cramped_room" and r["variant"] == "p2r")
    assert float(row["group_finals"].split(";")[0]) == pytest.approx((123.0 + 104.0) / 2)


def test_unknown_only_and_missing_methods_are_named(tmp_path, monkeypatch, capsys):
    assert main(["--scale", "smoke", "--only", "fig99", "--results", str(tmp_path)]) == 2
    assert "fig99" in capsys.readouterr().err
    assert main(["--scale", "smoke", "--only", "carl", "--results", str(tmp_path)]) == 2
    assert "not in the smoke grid" in capsys.readouterr().err
    monkeypatch.setattr(grid, "registered_methods", lambda: {"none"})
    outcome = run_suite("smoke", only=["table1"], results=tmp_path, dry_run=True)
    assert outcome.unavailable == ["p2r on cramped_room", "p2r on pommerman"]


def test_a_suite_killed_mid_cell_resumes_to_the_uninterrupted_result(smoke, tmp_path):
    """SIGKILL of the suite process while a cell trains (its first iteration checkpointed and logged, the second
    running): its worker dies with it, nothing compact is published, and the next invocation resumes the cell
    from the checkpoint to exactly the uninterrupted run's logs, summary and embeddings.

    The kill is timed after iteration 1's row reached its last CSV file (time/elapsed_s), so it lands inside
    iteration 2 and the resume point is known."""
    import signal
    import subprocess
    import time

    store, _ = smoke
    cell = make_cell(SCALES["smoke"], "cramped_room", "p2r")
    command = [sys.executable, str(ROOT / "benchmarks" / "suite.py"), "--scale", "smoke", "--only", "cramped_room",
               "p2r", "fig4", "--results", str(tmp_path)]
    killed = Store.for_scale("smoke", tmp_path)
    checkpoint = killed.run_dir(cell.id) / "checkpoint.pt"
    last_file = killed.run_dir(cell.id) / "logs" / "scalars" / "time" / "elapsed_s.csv"
    suite = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not (last_file.exists() and last_file.read_text()) and suite.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    suite.send_signal(signal.SIGKILL)
    suite.wait()
    assert checkpoint.exists(), "the cell wrote no checkpoint before the deadline"
    log = (killed.run_dir(cell.id) / "cell.log").read_text()
    worker = int(log.split(", pid ")[1].split()[0])
    for _ in range(200):  # the worker follows the suite (jobs.follow)
        if not os.path.exists(f"/proc/{worker}") or "zombie" in open(f"/proc/{worker}/status").read():
            break
        time.sleep(0.05)
    else:
        pytest.fail(f"the cell's worker {worker} outlived the killed suite")
    assert not killed.cell_done(cell)
    resumed = run_suite("smoke", only=["cramped_room", "p2r", "fig4"], results=tmp_path)
    assert resumed.ok and resumed.cells_run == [cell.id]
    record = killed.cell_record(cell.id)
    assert record["resumed_at_iteration"] == 1
    ours, uninterrupted = killed.cell_dir(cell.id), store.cell_dir(cell.id)
    for path in sorted((uninterrupted / "logs" / "scalars").rglob("*.csv")):
        relative = path.relative_to(uninterrupted)
        if not str(relative).startswith("logs/scalars/time/"):  # wall-clock timings differ, nothing else may
            assert (ours / relative).read_text() == path.read_text(), relative
    for name in ("summary.json", "final_embeddings.json", "initial_embeddings.json"):
        assert (ours / name).read_text() == (uninterrupted / name).read_text(), name


def test_another_scale_adopts_the_cells_and_matches_of_the_same_configs(smoke, tmp_path, monkeypatch, capsys):
    """A cell is its config: a scale that repeats another's cells (full repeats quick's) takes them in, runs nothing,
    and reports the same numbers."""
    store, _ = smoke
    root = tmp_path / "results"
    shutil.copytree(store.root, root / "suite-smoke", symlinks=True)
    twin = dataclasses.replace(SCALES["smoke"], name="smoke-twin")
    monkeypatch.setitem(SCALES, "smoke-twin", twin)
    outcome = run_suite("smoke-twin", jobs=1, backend="local", results=root)
    assert outcome.cells_run == [] and outcome.matches_run == [] and not outcome.failed
    assert "adopted 8 finished cell(s)/match(es)" in capsys.readouterr().out
    twin_store = Store.for_scale("smoke-twin", root)
    assert sorted(p.name for p in twin_store.cells.iterdir()) == sorted(p.name for p in store.cells.iterdir())
    assert (twin_store.root / "table1.csv").read_text() == (store.root / "table1.csv").read_text()
    assert (twin_store.root / "fig6.csv").read_text() == (store.root / "fig6.csv").read_text()


def test_collapsed_embeddings_and_drawn_games_are_reported_not_crashed_on(tmp_path):
    """A mode whose test embeddings all sit at one point has no CRPB: Table 1 says so, the claim ranks it last; and
    the Pommerman claim reads the decisive games (a draw is neither side's win)."""
    scale = dataclasses.replace(SCALES["quick"], envs=("cramped_room",), variants=("p2r", "p2r-dis", "p2r-con", "none"))
    store = Store(tmp_path / "suite-test")
    store.ensure()
    cells = {(e, v): make_cell(scale, e, v) for e in scale.envs for v in scale.variants}
    fake_cell(store, cells[("cramped_room", "p2r")], {a: 1.0 for a in range(10)}, clustered(0.005))
    fake_cell(store, cells[("cramped_room", "p2r-dis")], {a: 1.0 for a in range(10)}, clustered(0.02))
    con = store.cell_dir(cells[("cramped_room", "p2r-con")].id)
    fake_cell(store, cells[("cramped_room", "p2r-con")], {a: 1.0 for a in range(10)})
    torch.save({"embedding": torch.zeros(10, 10, 8, dtype=torch.float64), "policy_id": torch.arange(10)[:, None].expand(10, 10),
                "policies_in_ratio": list(range(5)), "space": "poincare", "cluster_ratio": None,
                "cluster_ratio_undefined": "inter distance 0"}, con / "final_embeddings.pt")
    fake_cell(store, cells[("cramped_room", "none")], {a: 1.0 for a in range(10)})
    products = {p.name: p for p in make_all(Results(store, scale, cells))}
    row = next(r for r in read_rows(store.root / "table1.csv") if r["mode"] == "CON")
    assert row["ours"] == "" and any("undefined (embeddings collapsed)" in " ".join(line) for line in products["table1"].table)
    claim = next(c for c in products["claims"].claims if c.startswith("CRPB ENS < DIS < CON on cramped_room"))
    assert "CON collapsed" in claim and claim.endswith("-> holds")

    from benchmarks.suite.products import decisive_text, oriented

    drawn = oriented({"left_wins": 12, "right_wins": 4, "games": 200, "warmup_games": 0, "warmup_games_per_pairing": 0,
                      "pairings": 100}, True)
    assert drawn["win_rate"] == 0.06 and drawn["decisive"] == 16 and drawn["decisive_win_rate"] == 0.75
    assert (drawn["decisive_ci_low"], drawn["decisive_ci_high"]) == pytest.approx(wilson_interval(12, 16))
    assert decisive_text(drawn).startswith("0.75 [") and "of 16 decisive games (200 played)" in decisive_text(drawn)


def test_a_second_invocation_on_a_held_store_fails_naming_the_holder(tmp_path, capsys):
    """Two suites on one store would train the same cells into the same run directories at once."""
    store = Store.for_scale("smoke", tmp_path)
    with store.locked():
        assert main(["--scale", "smoke", "--results", str(tmp_path)]) == 2
        err = capsys.readouterr().err
        assert f"another suite invocation holds {store.root} (pid {os.getpid()})" in err
        assert main(["--scale", "smoke", "--dry-run", "--results", str(tmp_path)]) == 0  # a dry run only reads
