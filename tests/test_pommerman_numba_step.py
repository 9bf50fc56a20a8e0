"""numba_step.step_ against forward_model.step: bit-identical states and results over random play with resets, the
same at any numba thread count, and clear errors for states it cannot step. (Every conformance recording replays
exactly through both steps: tests/test_pommerman_conformance.py.)"""
import numba
import pytest
import torch

from envs.pommerman import constants as C
from envs.pommerman import numba_step
from envs.pommerman.board_generator import BoardPool
from envs.pommerman.forward_model import TIE, WIN, step
from envs.pommerman.numba_step import STATE_DTYPES, step_
from envs.pommerman.state import empty_state, initial_state

SLOTS = 2 * 3 + 10  # ammo up to 3 each at the start, plus every hidden ExtraBomb


def _fresh(pool: BoardPool, n: int, gen: torch.Generator):
    """Generated boards with off-distribution starts (as the stress recordings have) so that kicks, chains and
    rolling bombs happen often: can_kick for half the agents, ammo 1-3, blast strength 2-4."""
    state = initial_state(*pool.draw(n), bomb_slots=SLOTS)
    state["can_kick"] = torch.rand(n, 2, generator=gen) < 0.5
    state["ammo"] = torch.randint(1, 4, (n, 2), generator=gen)
    state["blast"] = torch.randint(2, 5, (n, 2), generator=gen)
    return state


def _actions(n: int, gen: torch.Generator) -> torch.Tensor:
    """Bomb with p = 0.2, otherwise uniform over Stop and the four moves."""
    moves = torch.randint(0, 5, (n, 2), generator=gen)
    return torch.where(torch.rand(n, 2, generator=gen) < 0.2, C.BOMB_ACTION, moves)


def _assert_same_state(got, want, k):
    for key in STATE_DTYPES:
        assert got[key].dtype == want[key].dtype, (k, key)
        if not torch.equal(got[key], want[key]):
            rows = (got[key] != want[key]).reshape(got.batch_size[0], -1).any(1).nonzero().flatten().tolist()
            raise AssertionError(f"step {k}: state[{key!r}] differs in games {rows[:10]}")


@pytest.mark.parametrize("dispatch", ["calling thread", "parallel tasks"])
def test_random_play_is_bit_identical_to_the_torch_step(one_thread, dispatch, monkeypatch):
    # one torch thread (tests/conftest.py): at these batch sizes more only fight numba's threads for the cores
    if dispatch == "parallel tasks":  # small batches run on the calling thread unless told otherwise
        monkeypatch.setattr(numba_step, "PARALLEL_FROM", 0)
    E, steps, max_steps = 256, 1000, 60  # a short limit so that games also end by timeout
    gen = torch.Generator().manual_seed(0)
    pool = BoardPool(gen, size=1024)
    ref = _fresh(pool, E, gen)
    ours = ref.clone()
    storage = {key: ours[key].data_ptr() for key in STATE_DTYPES}
    seen = dict(kicks=0, chains=0, rolling=0, reveals=0, pickups=0, wins=0, ties=0, timeouts=0, resets=0)
    for k in range(steps):
        act = _actions(E, gen)
        before = ours.clone()
        ref, want_r, want_d, want_res = step(ref, act, max_steps)
        got_r, got_d, got_res = step_(ours, act, max_steps)
        _assert_same_state(ours, ref, k)
        assert torch.equal(got_r, want_r) and got_r.dtype == torch.int64, k
        assert torch.equal(got_d, want_d) and got_d.dtype == torch.bool, k
        assert torch.equal(got_res, want_res) and got_res.dtype == torch.int64, k

        # what this step exercised (bombs keep their slot while they live)
        was, now = before["bomb_life"] > 0, ours["bomb_life"] > 0
        same = was & now & (before["bomb_seq"] == ours["bomb_seq"])
        seen["kicks"] += int((same & (ours["bomb_dir"] > 0) & (ours["bomb_dir"] != before["bomb_dir"])).sum())
        seen["rolling"] += int((now & (ours["bomb_dir"] > 0)).sum())
        gone = was & ~now
        by_fuse, early = gone & (before["bomb_life"] == 1), gone & (before["bomb_life"] > 1)
        seen["chains"] += int((by_fuse.any(1) & early.any(1)).sum())
        powerup = (ours["board"] >= C.EXTRA_BOMB) & (ours["board"] <= C.KICK)
        seen["reveals"] += int((powerup & (before["board"] == C.FLAMES)).sum())
        seen["pickups"] += int((ours["blast"] > before["blast"]).sum() + (ours["can_kick"] & ~before["can_kick"]).sum())
        seen["wins"] += int((got_res == WIN).sum())
        seen["ties"] += int((got_res == TIE).sum())
        seen["timeouts"] += int((got_d & ours["alive"].all(1)).sum())

        finished = got_d.nonzero().flatten()
        seen["resets"] += len(finished)
        if len(finished):
            fresh = _fresh(pool, len(finished), gen)
            ref[finished] = fresh
            ours[finished] = fresh
    assert {key: ours[key].data_ptr() for key in STATE_DTYPES} == storage, "step_ must write into the given tensors"
    assert all(v > 0 for v in seen.values()), seen


def test_results_do_not_depend_on_the_thread_count(monkeypatch):
    """Serially on the calling thread, in parallel tasks on one numba thread and on all of them: the same games."""
    threads = numba.get_num_threads()
    E = 300  # not a multiple of the games per parallel task
    gen = torch.Generator().manual_seed(1)
    pool = BoardPool(gen, size=512)
    one = _fresh(pool, E, gen)
    many = one.clone()
    try:
        for k in range(300):
            act = _actions(E, gen)
            monkeypatch.setattr(numba_step, "PARALLEL_FROM", E + 1)
            r1, d1, res1 = step_(one, act)
            monkeypatch.setattr(numba_step, "PARALLEL_FROM", 0)
            numba.set_num_threads(1 + k % 2 * (numba.config.NUMBA_NUM_THREADS - 1))  # 1 or all, by turns
            r2, d2, res2 = step_(many, act)
            _assert_same_state(many, one, k)
            assert torch.equal(r1, r2) and torch.equal(d1, d2) and torch.equal(res1, res2)
            finished = d1.nonzero().flatten()
            if len(finished):
                fresh = _fresh(pool, len(finished), gen)
                one[finished] = fresh
                many[finished] = fresh
    finally:
        numba.set_num_threads(threads)


def _state_and_actions(n=3):
    return empty_state(n), torch.zeros(n, 2, dtype=torch.long)


@pytest.mark.parametrize("device", ["meta"] + (["cuda"] if torch.cuda.is_available() else []))
def test_a_state_off_the_cpu_is_refused(device):
    state, act = _state_and_actions()
    with pytest.raises(ValueError, match=f"state\\['board'\\] is on {device}.*CPU tensors only"):
        step_(state.to(device), act)


def test_a_wrong_dtype_is_refused():
    state, act = _state_and_actions()
    state["ammo"] = state["ammo"].int()
    with pytest.raises(TypeError, match=r"state\['ammo'\] has dtype torch.int32; the compiled step takes torch.int64"):
        step_(state, act)
    state, act = _state_and_actions()
    with pytest.raises(TypeError, match="actions must be an int64 CPU tensor, got torch.int32"):
        step_(state, act.int())


def test_a_wrong_layout_is_refused():
    state, act = _state_and_actions()
    with pytest.raises(ValueError, match=r"actions has shape \(2, 2\); expected \(3, 2\)"):
        step_(state, act[:2])
    state = state.exclude("items")
    with pytest.raises(KeyError, match="state lacks \\['items'\\]"):
        step_(state, act)
    state, act = _state_and_actions()
    state["board"] = torch.zeros(3, 128, dtype=torch.int8)[:, ::2]
    with pytest.raises(ValueError, match=r"state\['board'\] is not contiguous"):
        step_(state, act)
    with pytest.raises(TypeError, match="state must be a TensorDict of batch \\[E\\].*got dict"):
        step_({}, act)
