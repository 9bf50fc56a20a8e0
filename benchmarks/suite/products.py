"""Table 1, Figs. 4-10, the SimpleAgent yardstick and the paper's claims, from the finished cells and matches.

Every number is computed here from the compact cell results (``cells/<id>/``: CSV logs, summary, embeddings) and
the match records (``matches/<id>.json``); each product is written as CSV + PNG. The rules, one for every claim:

- seed groups: policies ``{2g, 2g + 1}`` of a run (appendix B.3's "2 agents per seed"); a group's return at an
  iteration is the mean of its two policies' ``policy/sparse_return_<a>``; its final return is the mean over the
  last tenth of the iterations (the loop's ``final_sparse_return`` rule). Curves: mean over groups, band ±1 std.
- a difference of two methods' final returns: mean over groups ± its standard error, with a Welch t 95% interval;
- a CRPB's spread: the protocol draws 5 of the run's agents at random; the CRPB over every choice of 5 agents
  (each with all its test episodes; at most ``MAX_CHOICES`` seeded choices) gives its 2.5-97.5% range, and a
  difference of two runs' CRPB the range over every pair of choices. (A bootstrap over episodes would put
  duplicate episodes at distance 0 and bias eq. 15's intra term down.) Episode noise within a choice is not in it;
- a win rate: wins / games (a draw is not a win) with the 95% Wilson interval; the boundary is 50%.
Verdict: "holds" when the 95% interval lies on the claimed side of the boundary, "does not hold at this scale"
when it lies on the other side, "within noise" when it contains the boundary.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from benchmarks.suite.grid import (ABLATIONS, ENV_LABELS, METHODS, OVERCOOKED_LAYOUTS, P2R_MODES, VARIANT_LABELS,
                                   VARIANTS, Cell, Scale)
from benchmarks.suite.plan import FIG7_ENVS, Match, is_overcooked, pair, product_matches, snapshot_iterations
from benchmarks.suite.store import Store, read_json

# The paper's Table 1 (appendix B.1.2): CRPB of P2R-CON, P2R-DIS, P2R-ENS
PAPER_TABLE1 = {
    "cramped_room": {"p2r-con": 0.72, "p2r-dis": 0.58, "p2r": 0.22},
    "asymmetric_advantages": {"p2r-con": 0.82, "p2r-dis": 0.63, "p2r": 0.43},
    "coordination_ring": {"p2r-con": 0.85, "p2r-dis": 0.70, "p2r": 0.50},
    "forced_coordination": {"p2r-con": 0.79, "p2r-dis": 0.66, "p2r": 0.32},
    "counter_circuit": {"p2r-con": 0.76, "p2r-dis": 0.54, "p2r": 0.29},
    "pommerman": {"p2r-con": 0.75, "p2r-dis": 0.52, "p2r": 0.25},
}
MAX_CHOICES = 500
HOLDS, NOISE, FAILS = "holds", "within noise", "does not hold at this scale"


@dataclass
class Product:
    name: str
    title: str
    files: list[str] = field(default_factory=list)  # written, relative to the results directory
    table: list[list[str]] = field(default_factory=list)  # markdown rows, the first one the header
    notes: list[str] = field(default_factory=list)
    claims: list[str] = field(default_factory=list)


class Results:
    """The finished cells and matches of a scale, as the products read them."""

    def __init__(self, store: Store, scale: Scale, cells: dict):
        self.store, self.scale = store, scale
        self.cells = cells  # (env, variant) -> Cell, the whole grid
        self.done = {key: c for key, c in cells.items() if store.cell_done(c)}
        self._maps: dict = {}

    def cell(self, env: str, variant: str) -> Cell | None:
        return self.done.get((env, variant))

    def missing(self, pairs) -> list[str]:
        return [f"{VARIANT_LABELS[v]} on {e}" for e, v in pairs if (e, v) not in self.done]

    def scalar(self, cell: Cell, name: str) -> list[tuple[int, float]]:
        path = self.store.cell_dir(cell.id) / "logs" / "scalars" / f"{name}.csv"
        if not path.exists():
            return []
        return [(int(float(s)), float(v)) for s, v in csv.reader(path.open()) if s]

    def summary(self, cell: Cell) -> dict:
        return read_json(self.store.cell_dir(cell.id) / "summary.json") or {}

    def record(self, cell: Cell) -> dict:
        return self.store.cell_record(cell.id) or {}

    def embeddings(self, cell: Cell, stage: str) -> dict | None:
        path = self.store.cell_dir(cell.id) / f"{'final' if stage == 'trained' else 'initial'}_embeddings.pt"
        return torch.load(path, weights_only=True) if path.exists() else None

    def map_points(self, cell: Cell, stage: str, record: dict) -> torch.Tensor:
        """HoroPCA's 2-D map ``[5, K, 2]`` of the chosen agents' test-episode embeddings (fitted once per panel)."""
        from torchrl_p2r.horopca import HoroPCA

        key = (cell.id, stage)
        if key not in self._maps:
            z = record["embedding"][torch.as_tensor(record["policies_in_ratio"])].double()  # [5, K, d]
            flat = HoroPCA(n_components=2, c=cell.config["p2r"]["curvature"]).fit_transform(z.reshape(-1, z.shape[-1]))
            self._maps[key] = flat.reshape(*z.shape[:2], 2)
        return self._maps[key]

    def match(self, match: Match) -> dict | None:
        record = self.store.match_record(match.id)
        return record["result"] if record and record.get("status") == "done" else None


# ----- statistics ------------------------------------------------------------------------------------------------
def mean_std(values) -> tuple[float, float]:
    values = np.asarray(values, dtype=float)
    return float(values.mean()), float(values.std(ddof=1)) if values.size > 1 else 0.0


def welch(a, b) -> tuple[float, float, float, float]:
    """``mean(a) - mean(b)``, its standard error and Welch's t 95% interval."""
    from scipy import stats

    a, b = np.asarray(a, float), np.asarray(b, float)
    va = a.var(ddof=1) / a.size if a.size > 1 else 0.0
    vb = b.var(ddof=1) / b.size if b.size > 1 else 0.0
    d, se = float(a.mean() - b.mean()), math.sqrt(va + vb)
    if se == 0:
        return d, 0.0, d, d
    df = (va + vb) ** 2 / ((va**2 / (a.size - 1) if a.size > 1 else 0) + (vb**2 / (b.size - 1) if b.size > 1 else 0))
    t = float(stats.t.ppf(0.975, df))
    return d, se, d - t * se, d + t * se


def verdict(low: float, high: float, boundary: float = 0.0) -> str:
    return HOLDS if low > boundary else FAILS if high < boundary else NOISE


def combined(verdicts) -> str:
    verdicts = list(verdicts)
    if not verdicts:
        return "not measured"
    return FAILS if FAILS in verdicts else HOLDS if all(v == HOLDS for v in verdicts) else NOISE


def seed_groups(population: int) -> list[list[int]]:
    """Appendix B.3: two agents per seed; policies {2g, 2g+1} (a last odd policy is a group alone)."""
    return [list(range(g, min(g + 2, population))) for g in range(0, population, 2)]


def group_curves(results: Results, cell: Cell) -> tuple[list[int], np.ndarray]:
    """Iterations [T] and each seed group's mean sparse return there [G, T], from the per-policy logs."""
    population = cell.config["population"]
    per_policy = [dict(results.scalar(cell, f"policy/sparse_return_{a}")) for a in range(population)]
    iterations = sorted(set.intersection(*(set(p) for p in per_policy))) if per_policy else []
    values = np.array([[np.mean([per_policy[a][it] for a in group]) for it in iterations]
                       for group in seed_groups(population)])
    return iterations, values.reshape(len(seed_groups(population)), len(iterations))


def group_finals(values: np.ndarray) -> np.ndarray:
    """Each group's mean over the last tenth of the iterations (at least one)."""
    tail = max(1, values.shape[1] // 10)
    return values[:, -tail:].mean(1)


def crpb_over_choices(record: dict, c: float, limit: int = MAX_CHOICES, seed: int = 0) -> np.ndarray:
    """The CRPB (eq. 15) of every choice of ``CRPB_POLICIES`` of the run's agents, all test episodes of each."""
    import itertools

    from torchrl_p2r.experiment import CRPB_POLICIES
    from torchrl_p2r.metrics import crpb

    z = record["embedding"].double()  # [A, K, d]
    agents, k, d = z.shape
    n = min(CRPB_POLICIES, agents)
    choices = list(itertools.combinations(range(agents), n))
    if len(choices) > limit:
        keep = torch.randperm(len(choices), generator=torch.Generator().manual_seed(seed))[:limit]
        choices = [choices[i] for i in sorted(keep.tolist())]
    labels = torch.arange(n)[:, None].expand(n, k).reshape(-1)

    def one(choice) -> float:
        try:
            return crpb(z[list(choice)].reshape(-1, d), labels, c=c)
        except ValueError:  # every embedding of these agents at one point: no ratio exists (NaN, counted apart)
            return math.nan

    return np.array([one(choice) for choice in choices])


def difference_range(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float]:
    """Mean and 2.5-97.5% range of ``a - b`` over every pair of draws (independent runs)."""
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]  # choices with a defined ratio
    diff = (a[:, None] - b[None, :]).ravel()
    low, high = np.percentile(diff, [2.5, 97.5])
    return float(diff.mean()), float(low), float(high)


def fmt(x, digits=2) -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def write_csv(path: Path, header: list[str], rows: list[list]) -> None:
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        writer.writerows(rows)


def figure(ncols: int, nrows: int = 1, width: float = 4.0, height: float = 3.2):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(nrows, ncols, figsize=(width * ncols, height * nrows), squeeze=False)
    return plt, fig, axes


def integer_ticks():
    from matplotlib.ticker import MaxNLocator

    return MaxNLocator(integer=True)


def save(plt, fig, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ----- Fig. 4 and Fig. 8: returns over training per layout --------------------------------------------------------
def curves(results: Results, name: str, variants, title: str) -> Product:
    out = Product(name, title)
    layouts = [e for e in results.scale.envs if is_overcooked(e)]
    rows, finals = [], []
    plotted = [(env, [(v, results.cell(env, v)) for v in variants if results.cell(env, v)]) for env in layouts]
    plotted = [(env, cells) for env, cells in plotted if cells]
    out.notes += [f"missing: {', '.join(results.missing([(e, v) for e in layouts for v in variants]))}"] \
        if results.missing([(e, v) for e in layouts for v in variants]) else []
    if not plotted:
        out.notes.append("no finished cell yet")
        return out
    plt, fig, axes = figure(len(plotted))
    out.table.append(["layout", *[VARIANT_LABELS[v] for v in variants]])
    for ax, (env, cells) in zip(axes[0], plotted):
        row = {v: "—" for v in variants}
        for variant, cell in cells:
            iterations, values = group_curves(results, cell)
            if not iterations:
                continue
            mean, std = values.mean(0), values.std(0, ddof=1) if values.shape[0] > 1 else np.zeros(values.shape[1])
            frames = cell.config["num_envs"] * cell.config["steps_per_batch"]
            for t, it in enumerate(iterations):
                rows.append([env, variant, it, it * frames, mean[t], std[t], values.shape[0],
                             ";".join(f"{v:.4f}" for v in values[:, t])])
            final_mean, final_std = mean_std(group_finals(values))
            finals.append([env, variant, final_mean, final_std, values.shape[0],
                           ";".join(f"{v:.4f}" for v in group_finals(values))])
            row[variant] = f"{final_mean:.1f} ± {final_std:.1f}"
            ax.plot(iterations, mean, label=VARIANT_LABELS[variant])
            ax.fill_between(iterations, mean - std, mean + std, alpha=0.2)
        out.table.append([env, *row.values()])
        ax.set_title(ENV_LABELS[env])
        ax.set_xlabel("iteration")
        ax.xaxis.set_major_locator(integer_ticks())
        ax.set_ylabel("sparse return per episode")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    save(plt, fig, results.store.root / f"{name}.png")
    write_csv(results.store.root / f"{name}.csv",
              ["env", "variant", "iteration", "frames", "mean", "std", "groups", "group_values"], rows)
    write_csv(results.store.root / f"{name}_final.csv",
              ["env", "variant", "final_mean", "final_std", "groups", "group_finals"], finals)
    out.files += [f"{name}.png", f"{name}.csv", f"{name}_final.csv"]
    out.notes.append("cells: final sparse return, mean ± std over the seed groups (mean over the last tenth of "
                     "the iterations); curves: mean over the groups, band ±1 std")
    return out


def finals_of(results: Results, cell: Cell) -> np.ndarray | None:
    iterations, values = group_curves(results, cell)
    return group_finals(values) if iterations else None


def fig4_claim(results: Results) -> list[str]:
    """P2R >= every baseline on each layout: final mean over the seed groups, difference ± standard error."""
    lines = []
    for env in [e for e in results.scale.envs if is_overcooked(e)]:
        p2r = results.cell(env, "p2r")
        baselines = [(v, results.cell(env, v)) for v in METHODS if v != "p2r" and results.cell(env, v)]
        if p2r is None or not baselines:
            lines.append(f"P2R >= every baseline on {env}: not measured (P2R or every baseline missing)")
            continue
        ours = finals_of(results, p2r)
        baselines = [(v, c) for v, c in baselines if finals_of(results, c) is not None]
        if ours is None or not baselines:
            lines.append(f"P2R >= every baseline on {env}: not measured (no finished episode logged)")
            continue
        parts, verdicts = [], []
        for variant, cell in baselines:
            d, se, low, high = welch(ours, finals_of(results, cell))
            v = verdict(low, high)
            verdicts.append(v)
            parts.append(f"vs {VARIANT_LABELS[variant]} {d:+.1f} ± {se:.1f} [{low:+.1f}, {high:+.1f}] ({v})")
        missing = [VARIANT_LABELS[v] for v in METHODS if v != "p2r" and v not in dict(baselines)]
        lines.append(f"P2R >= every baseline on {env} (final return {ours.mean():.1f}, {len(ours)} seed groups): "
                     f"{'; '.join(parts)}{'; not measured: ' + ', '.join(missing) if missing else ''} "
                     f"-> {combined(verdicts)}")
    return lines


# ----- Table 1 ---------------------------------------------------------------------------------------------------
def table1(results: Results) -> Product:
    out = Product("table1", "Table 1: CRPB of P2R-CON, P2R-DIS, P2R-ENS (test episodes of 5 random agents)")
    modes = list(P2R_MODES)
    rows, draws, ours = [], {}, {}
    out.table.append(["env", *[f"{P2R_MODES[m]} ours [2.5-97.5% over agent choices]" for m in modes],
                      *[f"{P2R_MODES[m]} paper" for m in modes]])
    for env in results.scale.envs:
        line = [ENV_LABELS[env]]
        for variant in modes:
            cell = results.cell(env, variant)
            record = results.embeddings(cell, "trained") if cell else None
            value = record.get("cluster_ratio") if record else None
            if value is None:  # not run, or run with every test embedding at one point (no ratio exists)
                line.append("undefined (embeddings collapsed)" if record and record.get("cluster_ratio_undefined")
                            else "—")
                rows.append([env, P2R_MODES[variant], "", "", "", PAPER_TABLE1[env][variant], 0, 0, 0])
                continue
            boot = crpb_over_choices(record, cell.config["p2r"]["curvature"])
            draws[(env, variant)] = boot
            defined = boot[np.isfinite(boot)]
            low, high = np.percentile(defined, [2.5, 97.5])
            episodes = record["embedding"].shape[1]
            rows.append([env, P2R_MODES[variant], value, low, high, PAPER_TABLE1[env][variant], episodes, len(boot),
                         len(boot) - len(defined)])
            ours[(env, variant)] = value
            undefined = f"; {len(boot) - len(defined)} of {len(boot)} choices undefined" if len(defined) < len(boot) else ""
            line.append(f"{value:.2f} [{low:.2f}, {high:.2f}{undefined}]")
        out.table.append(line + [f"{PAPER_TABLE1[env][m]:.2f}" for m in modes])
    write_csv(results.store.root / "table1.csv",
              ["env", "mode", "ours", "range_low", "range_high", "paper", "test_episodes_per_policy",
               "agent_choices", "agent_choices_undefined"], rows)
    out.files.append("table1.csv")
    if draws:
        plt, fig, axes = figure(1, width=max(6.0, 1.6 * len(results.scale.envs)))
        ax = axes[0][0]
        envs = results.scale.envs
        for j, variant in enumerate(modes):
            x = np.arange(len(envs)) + (j - 1) * 0.27
            ax.bar(x, [ours.get((e, variant), np.nan) for e in envs], width=0.25, label=f"{P2R_MODES[variant]} ours")
            ax.scatter(x, [PAPER_TABLE1[e][variant] for e in envs], marker="_", s=300, color="k",
                       label="paper" if j == 0 else None, zorder=3)
        ax.set_xticks(np.arange(len(envs)), [ENV_LABELS[e] for e in envs], fontsize=8)
        ax.set_ylabel("CRPB (lower: agents told apart)")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3, axis="y")
        save(plt, fig, results.store.root / "table1.png")
        out.files.append("table1.png")
    out.notes.append("ours: the loop's CRPB (final_embeddings: the test episodes of 5 random agents, 10 each at "
                     "population 10, geodesic distances, eq. 15); range: 2.5-97.5% of the CRPB over every choice of "
                     "the 5 agents (the protocol's own random draw); a choice whose embeddings all sit at one point "
                     "has no ratio (undefined, counted); \"undefined (embeddings collapsed)\": every test embedding "
                     "of the run at one point")
    for env in results.scale.envs:
        # a run whose test embeddings all sit at one point tells no agent apart: ranked last (as a ratio of 1)
        collapsed = {v for v in modes if (record := results.embeddings(results.cell(env, v), "trained")
                                          if results.cell(env, v) else None) and record.get("cluster_ratio_undefined")}
        have = [v for v in modes if (env, v) in draws or v in collapsed]
        if len(have) < 3:
            out.claims.append(f"CRPB ENS < DIS < CON on {env}: not measured ({3 - len(have)} of the three missing)")
            continue
        parts, verdicts = [], []
        for label, (a, b) in (("DIS - ENS", ("p2r-dis", "p2r")), ("CON - DIS", ("p2r-con", "p2r-dis"))):
            if a in collapsed or b in collapsed:
                if a in collapsed and b in collapsed:
                    verdicts.append(NOISE)
                    parts.append(f"{label}: both collapsed")
                else:
                    verdicts.append(HOLDS if a in collapsed else FAILS)
                    parts.append(f"{label}: {P2R_MODES[a if a in collapsed else b]} collapsed")
                continue
            mean, low, high = difference_range(draws[(env, a)], draws[(env, b)])
            verdicts.append(verdict(low, high))
            parts.append(f"{label} {mean:+.3f} [{low:+.3f}, {high:+.3f}]")
        value = {v: "collapsed" if v in collapsed else f"{results.embeddings(results.cell(env, v), 'trained')['cluster_ratio']:.3f}"
                 for v in modes}
        out.claims.append(f"CRPB ENS < DIS < CON on {env}: ENS {value['p2r']}, DIS {value['p2r-dis']}, "
                          f"CON {value['p2r-con']}; {'; '.join(parts)} -> {combined(verdicts)}")
    return out


# ----- Pommerman: matches ----------------------------------------------------------------------------------------
def oriented(result: dict, left_is_row: bool) -> dict:
    """A match's counts from the row side's point of view."""
    wins, losses = (result["left_wins"], result["right_wins"]) if left_is_row else (result["right_wins"], result["left_wins"])
    games = result["games"]
    from torchrl_p2r.experiment import wilson_interval

    low, high = wilson_interval(wins, games)
    decisive = wins + losses  # games somebody won: a draw (both dead, or the 800-step timeout) is neither's
    d_low, d_high = wilson_interval(wins, decisive) if decisive else (math.nan, math.nan)
    return {"games": games, "wins": wins, "losses": losses, "draws": games - wins - losses, "win_rate": wins / games,
            "ci_low": low, "ci_high": high, "decisive": decisive,
            "decisive_win_rate": wins / decisive if decisive else math.nan, "decisive_ci_low": d_low,
            "decisive_ci_high": d_high, "warmup_games": result["warmup_games"],
            "warmup_games_per_pairing": result["warmup_games_per_pairing"], "pairings": result["pairings"]}


def win_text(entry: dict) -> str:
    return (f"{entry['win_rate']:.2f} [{entry['ci_low']:.2f}, {entry['ci_high']:.2f}] ({entry['games']} games: "
            f"{entry['wins']} won, {entry['losses']} lost)")


def decisive_text(entry: dict) -> str:
    if not entry["decisive"]:
        return f"no decisive game of {entry['games']}"
    return (f"{entry['decisive_win_rate']:.2f} [{entry['decisive_ci_low']:.2f}, {entry['decisive_ci_high']:.2f}] of "
            f"{entry['decisive']} decisive games ({entry['games']} played)")


def matrix(results: Results, name: str, variants, title: str) -> tuple[Product, dict]:
    out = Product(name, title)
    entries = {}
    envs = [e for e in results.scale.envs if not is_overcooked(e)]
    for env in envs:
        for i, a in enumerate(variants):
            for b in variants[i + 1:]:
                ca, cb = results.cell(env, a), results.cell(env, b)
                if ca is None or cb is None:
                    continue
                m = pair(results.scale, ca, cb)
                result = results.match(m)
                if result is None:
                    continue
                entries[(env, a, b)] = oriented(result, m.left.variant == a)
                entries[(env, b, a)] = oriented(result, m.left.variant == b)
    rows = [[env, r, c, e["games"], e["wins"], e["losses"], e["draws"], e["win_rate"], e["ci_low"], e["ci_high"],
             e["decisive_win_rate"], e["decisive_ci_low"], e["decisive_ci_high"],
             e["warmup_games"], e["warmup_games_per_pairing"]] for (env, r, c), e in entries.items()]
    missing = results.missing([(e, v) for e in envs for v in variants])
    if missing:
        out.notes.append(f"missing cells: {', '.join(missing)}")
    if not entries:
        out.notes.append("no finished match yet")
        return out, entries
    write_csv(results.store.root / f"{name}.csv", ["env", "row", "column", "games", "row_wins", "column_wins", "draws",
                                                   "row_win_rate", "ci_low", "ci_high", "row_decisive_win_rate",
                                                   "decisive_ci_low", "decisive_ci_high", "warmup_games",
                                                   "warmup_games_per_pairing"], rows)
    plt, fig, axes = figure(len(envs), width=1.3 * len(variants) + 2, height=1.1 * len(variants) + 1.5)
    for ax, env in zip(axes[0], envs):
        grid = np.full((len(variants), len(variants)), np.nan)
        for i, r in enumerate(variants):
            for j, c in enumerate(variants):
                if (env, r, c) in entries:
                    e = entries[(env, r, c)]
                    grid[i, j] = e["win_rate"]
                    ax.text(j, i, f"{e['win_rate']:.2f}\n[{e['ci_low']:.2f},{e['ci_high']:.2f}]\n{e['games']} g",
                            ha="center", va="center", fontsize=7)
        ax.imshow(grid, vmin=0, vmax=1, cmap="RdBu")
        labels = [VARIANT_LABELS[v] for v in variants]
        ax.set_xticks(range(len(variants)), labels, fontsize=8)
        ax.set_yticks(range(len(variants)), labels, fontsize=8)
        ax.set_xlabel("opponent")
        ax.set_ylabel("agent (its win rate)")
        ax.set_title(f"{ENV_LABELS[env]}: win rate of row vs column")
    save(plt, fig, results.store.root / f"{name}.png")
    out.files += [f"{name}.png", f"{name}.csv"]
    for env in envs:
        out.table.append(["agent \\ opponent", *[VARIANT_LABELS[v] for v in variants]])
        for r in variants:
            out.table.append([VARIANT_LABELS[r], *[win_text(entries[(env, r, c)]) if (env, r, c) in entries else "—"
                                                   for c in variants]])
    some = next(iter(entries.values()))
    out.notes.append(f"row's win rate against column after training over all games (draws count for neither; "
                     f"the claims read the share of decisive games won), 95% Wilson interval; "
                     f"each match: every agent of one run against every agent of the other, {some['pairings']} "
                     f"pairings, {some['warmup_games_per_pairing']} unscored warm-up games per pairing "
                     f"({some['warmup_games']} in all) before the scored games")
    return out, entries


def fig6_claim(results: Results, entries: dict) -> list[str]:
    lines = []
    for env in [e for e in results.scale.envs if not is_overcooked(e)]:
        others = [v for v in METHODS if v != "p2r"]
        have = [(v, entries[(env, "p2r", v)]) for v in others if (env, "p2r", v) in entries]
        if not have:
            lines.append(f"P2R wins > 50% of its decisive games against every other method on {env}: not measured")
            continue
        # on the decisive games: with draws in the count neither side can pass 50% once most games are drawn
        verdicts = [NOISE if not e["decisive"] else verdict(e["decisive_ci_low"], e["decisive_ci_high"], 0.5)
                    for _, e in have]
        parts = [f"vs {VARIANT_LABELS[v]} {decisive_text(e)}, {e['draws']} draws ({vd})"
                 for (v, e), vd in zip(have, verdicts)]
        missing = [VARIANT_LABELS[v] for v in others if (env, "p2r", v) not in entries]
        lines.append(f"P2R wins > 50% of its decisive games against every other method on {env}: {'; '.join(parts)}"
                     f"{'; not measured: ' + ', '.join(missing) if missing else ''} -> {combined(verdicts)}")
    return lines


def fig5(results: Results) -> Product:
    out = Product("fig5", "Fig. 5: win rate of each method's agents against plain-PPO agents over training")
    rows = []
    envs = [e for e in results.scale.envs if not is_overcooked(e)]
    plotted = {}
    for env in envs:
        cells = {(e, v): c for (e, v), c in results.done.items() if e == env and v in METHODS}
        for m in product_matches("fig5", results.scale, cells):
            result = results.match(m)
            if result is None:
                continue
            entry = oriented(result, m.left.variant != "none")
            method = m.left.variant if m.left.variant != "none" else m.right.variant
            frames = m.left.config["num_envs"] * m.left.config["steps_per_batch"]
            iteration = m.left_iteration
            rows.append([env, method, iteration, iteration * frames, entry["games"], entry["wins"], entry["losses"],
                         entry["draws"], entry["win_rate"], entry["ci_low"], entry["ci_high"], entry["warmup_games"]])
            plotted.setdefault((env, method), []).append((iteration, entry))
    missing = results.missing([(e, v) for e in envs for v in METHODS])
    if missing:
        out.notes.append(f"missing cells: {', '.join(missing)}")
    if not rows:
        out.notes.append("no finished match yet")
        return out
    write_csv(results.store.root / "fig5.csv", ["env", "method", "iteration", "frames", "games", "wins", "ppo_wins",
                                                "draws", "win_rate", "ci_low", "ci_high", "warmup_games"], rows)
    plt, fig, axes = figure(len(envs))
    for ax, env in zip(axes[0], envs):
        for (e, method), points in sorted(plotted.items()):
            if e != env:
                continue
            points.sort(key=lambda p: p[0])
            x = [p[0] for p in points]
            y = np.array([p[1]["win_rate"] for p in points])
            err = np.array([[y[i] - p[1]["ci_low"], p[1]["ci_high"] - y[i]] for i, p in enumerate(points)]).T
            ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label=VARIANT_LABELS[method])
        ax.axhline(0.5, color="k", lw=0.8, ls="--")
        ax.set_ylim(0, 1)
        ax.set_xlabel("iteration (snapshot)")
        ax.xaxis.set_major_locator(integer_ticks())
        ax.set_ylabel("win rate vs PPO (95% Wilson)")
        ax.set_title(ENV_LABELS[env])
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    save(plt, fig, results.store.root / "fig5.png")
    out.files += ["fig5.png", "fig5.csv"]
    methods = [v for v in METHODS if v != "none"]
    iterations = sorted({r[2] for r in rows})
    out.table.append(["method", *[f"iteration {it}" for it in iterations]])
    for method in methods:
        by_it = {r[2]: r for r in rows if r[1] == method}
        if by_it:
            out.table.append([VARIANT_LABELS[method], *[f"{by_it[it][8]:.2f} [{by_it[it][9]:.2f}, {by_it[it][10]:.2f}] "
                                                        f"({by_it[it][4]} g)" if it in by_it else "—"
                                                        for it in iterations]])
    out.notes.append("each method's snapshot at an iteration against plain PPO's snapshot at the same iteration; "
                     "draws count for neither")
    return out


def simple_agent(results: Results) -> Product:
    out = Product("simple_agent", "The outside yardstick: each Pommerman cell's trained agents against SimpleAgent")
    rows = []
    envs = [e for e in results.scale.envs if not is_overcooked(e)]
    for env in envs:
        cells = {(e, v): c for (e, v), c in results.done.items() if e == env}
        for m in product_matches("simple_agent", results.scale, cells):
            result = results.match(m)
            if result is None:
                continue
            entry = oriented(result, True)
            rows.append([env, m.left.variant, entry["games"], entry["wins"], entry["losses"], entry["draws"],
                         entry["win_rate"], entry["ci_low"], entry["ci_high"], entry["warmup_games"]])
    if not rows:
        out.notes.append("no finished match yet")
        return out
    order = list(VARIANTS)
    rows.sort(key=lambda r: (r[0], order.index(r[1])))
    write_csv(results.store.root / "simple_agent.csv", ["env", "variant", "games", "wins", "simple_agent_wins",
                                                        "draws", "win_rate", "ci_low", "ci_high", "warmup_games"], rows)
    plt, fig, axes = figure(1, width=max(5.0, 0.9 * len(rows)))
    ax = axes[0][0]
    y = np.array([r[6] for r in rows])
    err = np.array([[r[6] - r[7], r[8] - r[6]] for r in rows]).T
    ax.bar(range(len(rows)), y, yerr=err, capsize=3)
    ax.set_xticks(range(len(rows)), [VARIANT_LABELS[r[1]] for r in rows], fontsize=8)
    ax.set_ylim(0, 1)
    ax.set_ylabel("win rate vs SimpleAgent (95% Wilson)")
    ax.grid(alpha=0.3, axis="y")
    save(plt, fig, results.store.root / "simple_agent.png")
    out.files += ["simple_agent.png", "simple_agent.csv"]
    out.table.append(["variant", "win rate vs SimpleAgent [95%]", "games", "SimpleAgent wins", "draws", "warm-up games"])
    out.table += [[VARIANT_LABELS[r[1]], f"{r[6]:.2f} [{r[7]:.2f}, {r[8]:.2f}]", str(r[2]), str(r[4]), str(r[5]),
                   str(r[9])] for r in rows]
    out.notes.append("SimpleAgent (envs.pommerman.simple_agent) in slot 1; the agents embed it from the unscored "
                     "warm-up games like any unseen opponent")
    return out


# ----- Figs. 7 and 10: HoroPCA maps ------------------------------------------------------------------------------
def maps(results: Results, name: str, envs, title: str) -> Product:
    out = Product(name, title)
    panels = []
    for env in envs:
        cell = results.cell(env, "p2r")
        if cell is None:
            out.notes.append(f"missing: P2R on {env}")
            continue
        for stage in ("initial", "trained"):
            record = results.embeddings(cell, stage)
            if record is not None:
                panels.append((env, stage, cell, record))
    if not panels:
        out.notes.append("no finished P2R cell yet")
        return out
    rows = []
    plt, fig, axes = figure(2, nrows=math.ceil(len(panels) / 2), width=3.4, height=3.4)
    import matplotlib.patches as patches

    for ax in axes.flat[len(panels):]:
        ax.axis("off")
    for ax, (env, stage, cell, record) in zip(axes.flat, panels):
        c = cell.config["p2r"]["curvature"]
        chosen = torch.as_tensor(record["policies_in_ratio"])
        xy = results.map_points(cell, stage, record)  # [5, K, 2]
        for i, policy in enumerate(chosen.tolist()):
            ax.scatter(xy[i, :, 0], xy[i, :, 1], s=14, label=f"agent {policy}")
            rows += [[env, stage, policy, k, float(xy[i, k, 0]), float(xy[i, k, 1]), record.get("cluster_ratio")]
                     for k in range(xy.shape[1])]
        radius = 1 / math.sqrt(c)  # the disk's boundary; the view zooms in on points near the centre
        extent = min(radius * 1.05, max(float(xy.abs().max()) * 1.25, 1e-4))
        if extent >= radius:
            ax.add_patch(patches.Circle((0, 0), radius, fill=False, lw=0.8))
        ax.set_xlim(-extent, extent)
        ax.set_ylim(-extent, extent)
        ax.set_aspect("equal")
        zoom = f", view x{radius / extent:.0f}" if extent < radius else ""
        ax.set_title(f"{ENV_LABELS[env]} {stage}\nCRPB {fmt(record.get('cluster_ratio'), 3)}{zoom}", fontsize=9)
        ax.legend(fontsize=6, loc="lower right")
    save(plt, fig, results.store.root / f"{name}.png")
    write_csv(results.store.root / f"{name}.csv", ["env", "stage", "policy", "episode", "x", "y", "crpb"], rows)
    out.files += [f"{name}.png", f"{name}.csv"]
    out.table.append(["env", "CRPB initial", "CRPB trained"])
    for env in envs:
        got = {stage: record.get("cluster_ratio") for e, stage, _, record in panels if e == env}
        if got:
            out.table.append([env, fmt(got.get("initial"), 3), fmt(got.get("trained"), 3)])
    out.notes.append("P2R (ENS) embeddings of the test episodes of 5 random agents, one colour per agent, mapped to "
                     "the Poincaré disk by HoroPCA (torchrl_p2r.horopca, fitted per panel); initial: the same "
                     "protocol on the untrained population and encoder (iteration 0 of the run's seed)")
    return out


def make_all(results: Results) -> list[Product]:
    """Every product from what is finished; the claims come last, from the products' own numbers."""
    products = [table1(results),
                curves(results, "fig4", METHODS, "Fig. 4: mean sparse return over training per layout"),
                fig5(results)]
    fig6, entries6 = matrix(results, "fig6", METHODS, "Fig. 6: cross-method win rates after training (Pommerman)")
    products.append(fig6)
    products.append(maps(results, "fig7", [e for e in FIG7_ENVS if e in results.scale.envs],
                         "Fig. 7: P2R embeddings, initial and trained (HoroPCA)"))
    products.append(curves(results, "fig8", ABLATIONS, "Fig. 8: ablations' returns per layout (ENS, DIS, CON, PPO)"))
    fig9, _ = matrix(results, "fig9", ABLATIONS, "Fig. 9: ablations' win rates after training (Pommerman)")
    products.append(fig9)
    products.append(maps(results, "fig10", list(results.scale.envs), "Fig. 10: P2R embeddings on every env (HoroPCA)"))
    products.append(simple_agent(results))
    claims = Product("claims", "The paper's claims at this scale")
    claims.claims = fig4_claim(results) + products[0].claims + fig6_claim(results, entries6)
    products[0].claims = []
    write_csv(results.store.root / "claims.csv", ["claim", "verdict", "numbers"],
              [[line.split(":")[0].split(" (")[0], line.rsplit("-> ", 1)[-1] if "-> " in line else "not measured", line]
               for line in claims.claims])
    claims.files.append("claims.csv")
    products.append(claims)
    return products


__all__ = ["OVERCOOKED_LAYOUTS", "Product", "Results", "make_all", "snapshot_iterations"]
