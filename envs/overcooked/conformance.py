"""Replay games recorded from the reference (spec §11) and list every mismatch.

    python -m envs.overcooked.conformance FILE [FILE ...]

A file holds JSON lines (gzipped or not): per episode an ``episode`` header, 400 ``step`` lines and a ``final`` line.
All episodes of a file are replayed together as one batch, starting from each episode's first recorded state.
"""
from __future__ import annotations

import argparse
import gzip
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import torch

from .dynamics import RewardParams, step
from .layouts import Layout, parse_layout
from .observations import featurized, lossless
from .state import OvercookedState
from .tables import COOK_TIME, DISH, NOTHING, ONION, SOUP, SOUP_ONIONS, LayoutTables, pot_code, pot_onions_tick

_NAME_TO_OBJECT = {"onion": ONION, "dish": DISH}
_OBJECT_TO_NAME = {NOTHING: None, ONION: "onion", DISH: "dish"}
_READY_SOUP = {"name": "soup", "onions": SOUP_ONIONS, "tomatoes": 0, "tick": COOK_TIME, "ready": True}


@dataclass(frozen=True)
class Mismatch:
    episode: int
    step: int
    field: str
    expected: object
    got: object

    def __str__(self):
        return f"episode {self.episode} step {self.step} {self.field}: expected {self.expected!r}, got {self.got!r}"


@dataclass
class Episode:
    header: dict
    steps: list[dict]
    final: dict


def read_episodes(path: str | Path) -> list[Episode]:
    path = Path(path)
    opener = gzip.open if path.suffix == ".gz" else open
    episodes: list[Episode] = []
    with opener(path, "rt") as f:
        for line in f:
            if not line.strip():
                continue
            rec = json.loads(line)
            kind = rec.get("kind")
            if kind == "episode":
                episodes.append(Episode(rec, [], {}))
            elif kind == "step":
                episodes[-1].steps.append(rec)
            elif kind == "final":
                episodes[-1].final = rec
            else:
                raise ValueError(f"{path}: unknown record kind {kind!r} (expected episode, step or final)")
    return episodes


def layout_of(header: dict) -> Layout:
    """The recorded grid with the start digits put back on the recorded start cells."""
    rows = [list(r) for r in header["grid"]]
    for digit, (x, y) in zip("12", header["start_positions"]):
        rows[y][x] = digit
    return parse_layout(["".join(r) for r in rows], name=header.get("layout", "recorded"))


def _object_code(obj) -> int:
    if obj is None:
        return NOTHING
    if isinstance(obj, str) and obj in _NAME_TO_OBJECT:
        return _NAME_TO_OBJECT[obj]
    if isinstance(obj, dict) and all(obj.get(k) == v for k, v in _READY_SOUP.items()):
        return SOUP
    raise ValueError(f"object {obj!r} cannot occur under the 2019 onion-only rules")


def _object_record(code: int):
    return dict(_READY_SOUP) if code == SOUP else _OBJECT_TO_NAME[code]


def state_from_records(records: list[dict], layout: Layout, tables: LayoutTables) -> OvercookedState:
    """An OvercookedState holding the recorded states (one game per record)."""
    E = len(records)
    s = OvercookedState.start(tables, E)
    for e, rec in enumerate(records):
        s.timestep[e] = rec["timestep"]
        for i, p in enumerate(rec["players"]):
            s.pos[e, i] = layout.cell(*p["pos"])
            s.ori[e, i] = p["or"]
            s.held[e, i] = _object_code(p["held"])
        for k, pot in enumerate(rec["pots"]):
            if layout.cell(*pot["pos"]) != tables.pot_cells_list[k]:
                raise ValueError(f"pot {k} recorded at {pot['pos']}, but the layout's pot {k} is at "
                                 f"{layout.xy(tables.pot_cells_list[k])}")
            if pot.get("tomatoes", 0) or not (0 <= pot["onions"] <= SOUP_ONIONS and -1 <= pot["tick"] <= COOK_TIME):
                raise ValueError(f"pot {pot!r} cannot occur under the 2019 onion-only rules")
            s.pots[e, k] = pot_code(pot["onions"], pot["tick"])
        for x, y, obj in rec["counters"]:
            if layout.cell(x, y) not in layout.counter_cells:
                raise ValueError(f"an object {obj!r} is recorded at ({x}, {y}), which is not a counter")
            s.counters[e, layout.counter_cells.index(layout.cell(x, y))] = _object_code(obj)
    return s


def state_records(state: OvercookedState, layout: Layout) -> list[dict]:
    """The states in the recording's format (cook_time omitted), one dict per game."""
    out = []
    pots = layout.pot_cells
    for e in range(state.pos.shape[0]):
        pos, ori, held = state.pos[e].tolist(), state.ori[e].tolist(), state.held[e].tolist()
        onions, ticks = zip(*(pot_onions_tick(code) for code in state.pots[e, :len(pots)].tolist()))
        counters = state.counters[e].tolist()
        out.append({
            "timestep": int(state.timestep[e]),
            "players": [{"pos": list(layout.xy(pos[i])), "or": ori[i], "held": _object_record(held[i])}
                        for i in range(2)],
            "pots": [{"pos": list(layout.xy(c)), "onions": onions[k], "tomatoes": 0, "tick": ticks[k],
                      "cooking": 0 <= ticks[k] < COOK_TIME, "ready": ticks[k] >= COOK_TIME}
                     for k, c in enumerate(pots)],
            "counters": [[*layout.xy(c), _object_record(o)] for c, o in zip(layout.counter_cells, counters)
                         if o != NOTHING],
        })
    return out


def _compare_states(expected: dict, got: dict, episode: int, t: int) -> list[Mismatch]:
    out = []
    if expected["timestep"] != got["timestep"]:
        out.append(Mismatch(episode, t, "timestep", expected["timestep"], got["timestep"]))
    for i in range(2):
        for key in ("pos", "or", "held"):
            if expected["players"][i][key] != got["players"][i][key]:
                out.append(Mismatch(episode, t, f"players[{i}].{key}", expected["players"][i][key],
                                    got["players"][i][key]))
    for k, (pe, pg) in enumerate(zip(expected["pots"], got["pots"])):
        for key in ("pos", "onions", "tomatoes", "tick", "cooking", "ready"):
            if pe[key] != pg[key]:
                out.append(Mismatch(episode, t, f"pots[{k}].{key}", pe[key], pg[key]))
    exp_counters = sorted(expected["counters"], key=lambda c: (c[1], c[0]))
    if exp_counters != got["counters"]:
        out.append(Mismatch(episode, t, "counters", exp_counters, got["counters"]))
    return out


def _dense_lossless(nonzeros: list, layout: Layout) -> torch.Tensor:
    dense = torch.zeros(26, layout.height, layout.width)
    if nonzeros:
        x, y, c, v = torch.tensor(nonzeros).T
        dense[c, y, x] = v.float()
    return dense


def _compare_obs(expected: dict, feat: torch.Tensor, loss: torch.Tensor, layout: Layout, episode: int,
                 t: int) -> list[Mismatch]:
    out = []
    for k in range(2):
        exp_f = torch.tensor(expected["featurize"][k], dtype=torch.float32)
        bad = (exp_f != feat[k]).nonzero().flatten().tolist()
        for j in bad:
            out.append(Mismatch(episode, t, f"featurize[{k}][{j}]", exp_f[j].item(), feat[k, j].item()))
        exp_l = _dense_lossless(expected["lossless_nz"][k], layout)
        for c, y, x in (exp_l != loss[k]).nonzero().tolist():
            out.append(Mismatch(episode, t, f"lossless[{k}][x={x},y={y},c={c}]", exp_l[c, y, x].item(),
                                loss[k, c, y, x].item()))
    return out


def replay(path: str | Path, device: str = "cpu") -> list[Mismatch]:
    """Replay every episode of a recording from its first state; returns all mismatches (empty when exact)."""
    episodes = read_episodes(path)
    if not episodes:
        raise ValueError(f"{path}: no episode in the file")
    header = episodes[0].header
    layout = layout_of(header)
    if any(ep.header["grid"] != header["grid"] for ep in episodes):
        raise ValueError(f"{path}: the episodes of one file must share a grid")
    p = header.get("rew_shaping_params", {})
    rewards = RewardParams(placement_in_pot=p.get("PLACEMENT_IN_POT_REW", 3), dish_pickup=p.get("DISH_PICKUP_REWARD", 3),
                           soup_pickup=p.get("SOUP_PICKUP_REWARD", 5))
    horizon = header.get("horizon", 400)
    tables = LayoutTables(layout, device)
    mismatches: list[Mismatch] = []
    start = OvercookedState.start(tables, 1)
    expected_start = state_records(start, layout)[0]
    for e, ep in enumerate(episodes):
        if ep.steps and ep.steps[0]["t"] == 0:
            mismatches += _compare_states(ep.steps[0]["state"], expected_start, e, -1)
    num_steps = len(episodes[0].steps)
    if any(len(ep.steps) != num_steps or not ep.final for ep in episodes):
        raise ValueError(f"{path}: every episode needs the same number of steps and a final line")
    state = state_from_records([ep.steps[0]["state"] for ep in episodes], layout, tables)
    returns = [0.0] * len(episodes)
    for t in range(num_steps + 1):
        got = state_records(state, layout)
        feat, loss = featurized(state, tables, horizon), lossless(state, tables, horizon)
        for e, ep in enumerate(episodes):
            rec = ep.steps[t] if t < num_steps else ep.final
            mismatches += _compare_states(rec["state"], got[e], e, t)
            mismatches += _compare_obs(rec["obs"], feat[e], loss[e], layout, e, t)
        if t == num_steps:
            break
        actions = torch.tensor([ep.steps[t]["action"] for ep in episodes], device=device)
        sparse, shaped = step(state, actions, tables, rewards)
        for e, ep in enumerate(episodes):
            rec = ep.steps[t]
            sp, sh = sparse[e].tolist(), shaped[e].tolist()
            returns[e] += sum(sp)
            if sp != [float(r) for r in rec["sparse_by_agent"]]:
                mismatches.append(Mismatch(e, t, "sparse_by_agent", rec["sparse_by_agent"], sp))
            if sum(sp) != rec["sparse"]:
                mismatches.append(Mismatch(e, t, "sparse", rec["sparse"], sum(sp)))
            if sh != [float(r) for r in rec["shaped_by_agent"]]:
                mismatches.append(Mismatch(e, t, "shaped_by_agent", rec["shaped_by_agent"], sh))
            done = int(state.timestep[e]) >= horizon
            if done != (t == num_steps - 1):
                mismatches.append(Mismatch(e, t, "done", t == num_steps - 1, done))
    for e, ep in enumerate(episodes):
        if ep.final and ep.final.get("return_sparse") is not None and returns[e] != ep.final["return_sparse"]:
            mismatches.append(Mismatch(e, len(ep.steps), "return_sparse", ep.final["return_sparse"], returns[e]))
    return mismatches


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("files", nargs="+", help="recordings in the conformance format (.jsonl or .jsonl.gz)")
    parser.add_argument("--max-shown", type=int, default=20, help="mismatches printed per file")
    args = parser.parse_args(argv)
    failed = 0
    for f in args.files:
        mismatches = replay(f)
        print(f"{f}: {'OK' if not mismatches else f'{len(mismatches)} mismatches'}")
        for m in mismatches[: args.max_shown]:
            print(f"  {m}")
        failed += bool(mismatches)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
