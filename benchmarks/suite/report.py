"""REPORT.md: every product with the command that makes it, the claims, the cells with their wall times."""
from __future__ import annotations

import time

from benchmarks.suite.grid import ENVS, VARIANT_LABELS, Scale
from benchmarks.suite.products import Product, Results


def markdown_table(rows: list[list[str]]) -> list[str]:
    if not rows:
        return []
    out = ["| " + " | ".join(map(str, rows[0])) + " |", "|" + "---|" * len(rows[0])]
    return out + ["| " + " | ".join(map(str, r)) + " |" for r in rows[1:]]


def product_command(scale: Scale, product: str) -> str:
    return f"python benchmarks/suite.py --scale {scale.name} --only {product}"


def write_report(results: Results, products: list[Product], invocation: str, failures: list[dict],
                 unavailable: list[str]) -> str:
    scale, store = results.scale, results.store
    lines = [f"# Comparison suite, scale `{scale.name}`", "",
             f"{scale.note}.", "",
             f"Written {time.strftime('%Y-%m-%d %H:%M')} by `{invocation}`. Every number below is computed by "
             "`benchmarks/suite/products.py` from the cells' compact results (`cells/<id>/`) and the match records "
             "(`matches/<id>.json`) in this directory.", ""]
    lines += ["## Grid", ""]
    grid = [["env", "variants", "iterations per cell", "envs x steps per iteration", "frames per cell", "population"]]
    for env in scale.envs:
        family = ENVS[env][0]
        config = next(c.config for (e, _), c in results.cells.items() if e == env)
        grid.append([env, ", ".join(VARIANT_LABELS[v] for v in scale.variants), scale.iterations[family],
                     f"{config['num_envs']} x {config['steps_per_batch']}", f"{config['frames']:,}",
                     config["population"]])
    lines += markdown_table(grid) + [""]
    if unavailable:
        lines += [f"Not run (method not in `torchrl_p2r.methods.METHODS`): {', '.join(unavailable)}.", ""]
    if failures:
        lines += ["**Failed in the last invocation** (the next one retries them from their checkpoints):", ""]
        lines += [f"- `{f['id']}` ({f['kind']}): {f['error']}" for f in failures] + [""]
    claims = next((p for p in products if p.name == "claims"), None)
    if claims:
        lines += ["## The paper's claims, with our numbers", "",
                  "Verdict: *holds* when the 95% interval lies on the claimed side, *does not hold at this scale* "
                  "when on the other, *within noise* when it contains the boundary (rules in "
                  "`benchmarks/suite/products.py`). The seed groups of one run trained together (they partnered each "
                  "other), so they are not independent seeds.", ""]
        lines += [f"- {c}" for c in claims.claims] + [""]
    for product in products:
        if product.name == "claims":
            continue
        lines += [f"## {product.title}", "", f"Made by `{product_command(scale, product.name)}` "
                  f"(files: {', '.join(f'`{f}`' for f in product.files) or 'none yet'}).", ""]
        png = next((f for f in product.files if f.endswith(".png")), None)
        if png:
            lines += [f"![{product.name}]({png})", ""]
        lines += markdown_table(product.table)
        lines += [""] + [f"- {n}" for n in product.notes] + [""]
    lines += cells_section(results) + matches_section(results) + protocol_section(scale)
    text = "\n".join(lines) + "\n"
    (store.root / "REPORT.md").write_text(text)
    return text


def cells_section(results: Results) -> list[str]:
    rows = [["cell", "status", "iterations", "frames", "wall s (training + overhead)", "resumed at", "final return",
             "eval"]]
    for (env, variant), cell in sorted(results.cells.items()):
        record = results.record(cell) if (env, variant) in results.done else {}
        failure = results.store.failure(cell.id)
        status = "done" if record else ("failed" if failure else "not run")
        summary = record.get("summary", {})
        evals = ", ".join(f"{k[5:]} {v:.3f}" for k, v in summary.items()
                          if k == "eval_sparse_return" or (k.startswith("eval_win_rate") and not k.endswith("_ci95")))
        rows.append([f"`{cell.id}`", status, record.get("iterations", "—"), f"{record['frames']:,}" if record else "—",
                     f"{record['wall_s']:.0f} ({record['train_s']:.0f} + {record['overhead_s']:.0f})" if record else "—",
                     record.get("resumed_at_iteration", "—") if record else "—",
                     f"{summary['final_sparse_return']:.2f}" if "final_sparse_return" in summary else "—", evals or "—"])
    return ["## Cells", "", "Wall time: training over every session (the loop's clock) + the last session's setup, "
            "test episodes and untrained map.", ""] + markdown_table(rows) + [""]


def matches_section(results: Results) -> list[str]:
    rows = [["match", "games", "left wins", "right wins", "draws", "warm-up games (unscored)", "wall s"]]
    for path in sorted(results.store.matches.glob("*.json")):
        record = results.store.match_record(path.stem)
        if record and record.get("status") == "done":
            r = record["result"]
            rows.append([f"`{path.stem}`", r["games"], r["left_wins"], r["right_wins"], r["draws"], r["warmup_games"],
                         f"{record['wall_s']:.0f}"])
    return ["## Matches", ""] + (markdown_table(rows) if len(rows) > 1 else ["none yet"]) + [""]


def protocol_section(scale: Scale) -> list[str]:
    return ["## Protocol", "",
            "- One run of population 10 per cell (smoke: 4); appendix B.3's 5 seeds x 2 agents are read as 5 seed "
            "groups of policies {2g, 2g+1} of that run, group g's initial weights drawn from seed g alone "
            "(`init_seeds=[0,1,2,3,4]`; smoke: `[0,1]`).",
            f"- Matches (`torchrl_p2r/matches.py`): every agent of one run against every agent of the other, "
            f"{scale.games_per_pairing} scored games per pairing (slots alternate), after "
            f"{scale.warmup_games_per_pairing} unscored warm-up games per pairing from which a table-route method "
            "(P2R, AMF, CARL) embeds the opponent it has never seen (its own encoder and table function on the "
            "opponent's segments); an online method (LIAM) embeds online; warm-up games are played only when a side "
            f"needs them. Against SimpleAgent (slot 1): {scale.simple_agent_games_per_agent} scored games per agent "
            f"after {scale.simple_agent_warmup_games} warm-up games. A win: the agent's sparse return is positive.",
            "- Win rates: wins / games with the 95% Wilson interval; Fig. 5 pairs each method's snapshot with plain "
            "PPO's snapshot at the same iteration.", ""]
