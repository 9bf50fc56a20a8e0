"""The step stream: what it hands over equals the collected batch, and LIAM's update fed by it in a second process
computes exactly what the sequential loop computes."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_experiment import rows, toy_config, toy_experiment  # noqa: E402

from torchrl_p2r.methods.liam_process import LIAMUpdateProcess  # noqa: E402
from torchrl_p2r.step_stream import StepStream  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_thread")


class Recorder:
    """A consumer that keeps a copy of every chunk it is told of, as it is told."""

    def __init__(self):
        self.chunks, self.opened = [], 0

    def open(self, buffer):
        self.buffer, self.opened = buffer, self.opened + 1

    def chunk(self, start, stop):
        self.chunks.append((start, stop, self.buffer[:, start:stop].clone()))

    def close(self):
        pass


def test_streamed_chunks_equal_the_collected_batch_and_unexpected_calls_pass_through(tmp_path):
    exp = toy_experiment(toy_config(method="liam"), tmp_path)  # batches of 20 steps, chunks of 5
    recorder = Recorder()
    stream = StepStream(["is_init", ("agents", "observation"), ("agents", "action"), ("agents", "liam_h")], 6, recorder)
    collector = exp._make_collector(2 * exp.frames_per_batch, stream)  # its spec probe calls the policy: not expected
    assert recorder.opened == 0 and not stream.complete
    for batches in (1, 2):
        recorder.chunks = []
        stream.expect(20)
        batch = next(collector).reshape(8, 20)
        assert stream.complete and recorder.opened == batches  # opened once per batch, at its first step
        assert [(a, b) for a, b, _ in recorder.chunks] == [(0, 6), (6, 12), (12, 18), (18, 20)]  # the last one short
        for start, stop, chunk in recorder.chunks:
            for key in chunk.keys(True, True):
                assert torch.equal(chunk.get(key), batch[:, start:stop].get(key)), (start, key)
    stream.expect(20)
    exp.collection_policy(stream=stream)(exp.make_env(8, seed=0).reset())  # one call seen ...
    assert not stream.complete  # ... of 20
    collector.shutdown()
    assert recorder.buffer.is_shared()  # a consumer in another process reads it in place


def test_first_step_keys_are_written_at_chunk_starts(tmp_path):
    exp = toy_experiment(toy_config(method="liam"), tmp_path)
    recorder = Recorder()
    state = ("agents", "liam_h")
    stream = StepStream(["is_init", ("agents", "observation"), state], 6, recorder, first_step_keys=[state])
    collector = exp._make_collector(exp.frames_per_batch, stream)
    stream.expect(20)
    batch = next(collector).reshape(8, 20)
    for start, stop, chunk in recorder.chunks:
        assert torch.equal(chunk.get(state)[:, 0], batch.get(state)[:, start]), start
        for key in ("is_init", ("agents", "observation")):
            assert torch.equal(chunk.get(key), batch[:, start:stop].get(key)), (start, key)
    collector.shutdown()
    with pytest.raises(ValueError, match="first_step_keys must be among its keys"):
        StepStream(["is_init"], 5, Recorder(), first_step_keys=[state])


def test_liam_loss_reads_its_first_step_keys_at_the_first_step_only(tmp_path):
    """What lets LIAM's stream write them at chunk starts only: the loss of a chunk ignores them elsewhere."""
    exp = toy_experiment(toy_config("overlap_representation=false", method="liam"), tmp_path)
    collector = exp._make_collector(exp.frames_per_batch)
    chunk = next(collector).reshape(8, 20)[:, 3:8]
    collector.shutdown()
    loss = exp.method.loss_module
    changed = chunk.clone()
    for key in loss.first_step_keys:
        value = changed.get(key)
        value[:, 1:] = (value[:, 1:] + 7).to(value.dtype)
    for key in ("loss_observation", "loss_action"):
        assert torch.equal(loss.terms(chunk)[key], loss.terms(changed)[key])
    changed.get(loss.first_step_keys[0])[:, 0] += 1.0  # ... and the first step's state is read
    assert not torch.equal(loss.terms(chunk)["loss_observation"], loss.terms(changed)["loss_observation"])


def test_step_stream_rejects_bad_sizes():
    with pytest.raises(ValueError, match="chunk_steps must be a positive int, got 0"):
        StepStream(["is_init"], 0, Recorder())
    with pytest.raises(ValueError, match="positive number of steps, got 0"):
        StepStream(["is_init"], 5, Recorder()).expect(0)


def test_liam_streamed_to_a_second_process_equals_the_sequential_loop_bit_for_bit(tmp_path, monkeypatch):
    """The update of each batch runs in a child process while the batch is collected; every weight, Adam moment and
    logged loss equals the sequential loop's (overlap_representation=false: no stream, the update after PPO)."""
    taken = []
    results = LIAMUpdateProcess.results
    monkeypatch.setattr(LIAMUpdateProcess, "results", lambda self: taken.append(self.process.pid) or results(self))
    streamed = toy_experiment(toy_config(method="liam"), tmp_path / "streamed")
    streamed.run()
    assert len(taken) == 4 and len(set(taken)) == 1  # every batch's update came from the one child
    sequential = toy_experiment(toy_config("overlap_representation=false", method="liam"), tmp_path / "sequential")
    sequential.run()
    a, b = streamed.method.state_dict(), sequential.method.state_dict()
    assert a.keys() == b.keys()
    for key in a:
        if isinstance(a[key], torch.Tensor):
            assert torch.equal(a[key], b[key]), key
    for moment in ("exp_avg", "exp_avg_sq"):
        for i, state in a["_extra_state"]["optimizer"]["state"].items():
            assert torch.equal(state[moment], b["_extra_state"]["optimizer"]["state"][i][moment]), (i, moment)
    for name in ("repr/loss_observation", "repr/loss_action", "ppo/loss_objective"):
        assert rows(tmp_path / "streamed", name) == rows(tmp_path / "sequential", name), name
    assert streamed.method.process.process is None  # the loop's end stopped the child


def test_a_dead_update_process_stops_the_update_naming_it(tmp_path):
    exp = toy_experiment(toy_config("frames=320", method="liam"), tmp_path)
    stream = exp.step_stream()
    collector = exp._make_collector(exp.frames_per_batch, stream)
    stream.expect(20)
    batch = next(collector).reshape(8, 20)
    collector.shutdown()
    child = exp.method.process.process
    os.kill(child.pid, signal.SIGKILL)
    child.join()
    with pytest.raises(RuntimeError, match=r"LIAM's update process \(pid \d+, exit code -9\)"):
        exp.method.update(batch, 1, exp.frames_per_batch)
    stream.close()


CHILD_OF_A_KILLED_RUN = """
import sys, time
sys.path.insert(0, {tests!r})
from test_experiment import toy_config, toy_experiment
exp = toy_experiment(toy_config(method="liam"), {run!r})
stream = exp.step_stream()
collector = exp._make_collector(exp.frames_per_batch, stream)
stream.expect(20)
next(collector)
print(exp.method.process.process.pid, flush=True)
time.sleep(600)
"""


def _ended(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return True
    return "State:\tZ" in state  # a zombie has ended (whoever adopted it has not reaped it yet)


def test_the_update_process_ends_when_its_run_is_killed(tmp_path):
    script = CHILD_OF_A_KILLED_RUN.format(tests=str(Path(__file__).resolve().parent), run=str(tmp_path / "run"))
    run = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        child = int(run.stdout.readline())
        assert not _ended(child)
        run.send_signal(signal.SIGKILL)
        run.wait(timeout=30)
        deadline = time.monotonic() + 30
        while not _ended(child) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _ended(child), f"LIAM's update process {child} outlived its killed run"
    finally:
        run.kill()


@pytest.mark.parametrize("overrides, method, streamed", [
    ([], "liam", True),
    (["overlap_representation=false"], "liam", False),  # the sequential loop: the update after PPO, in this thread
    (["collector.workers=2"], "liam", False),  # the policy runs in the workers: the update waits for the batch
    (["liam.bptt_steps=null"], "liam", False),  # one chunk is the whole batch: nothing to begin early
    ([], "p2r", False),  # a table method learns from its buffer
])
def test_which_runs_stream_their_update(tmp_path, overrides, method, streamed):
    exp = toy_experiment(toy_config(*overrides, method=method), tmp_path)
    assert (exp.step_stream() is not None) == streamed


def test_an_update_process_that_cannot_start_raises_and_the_stream_still_closes(tmp_path, monkeypatch):
    # e.g. a script without a __main__ guard: the spawned child re-imports it and its own start fails
    import multiprocessing.context

    def refuse(self):
        raise RuntimeError("cannot start a process here")

    monkeypatch.setattr(multiprocessing.context.SpawnProcess, "start", refuse)
    exp = toy_experiment(toy_config("frames=320", method="liam"), tmp_path)
    stream = exp.step_stream()
    collector = exp._make_collector(exp.frames_per_batch, stream)
    stream.expect(20)
    with pytest.raises(RuntimeError, match="cannot start a process here"):
        next(collector)
    collector.shutdown()
    stream.close()  # nothing was started: nothing to join (it used to fail on the unstarted process)
    assert exp.method.process.process is None and exp.method.process.conn is None
