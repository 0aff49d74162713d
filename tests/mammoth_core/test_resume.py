"""Exact resume: a net checkpointed at epoch e and resumed in a new process follows, bit for bit,
the trajectory of one never interrupted (weights, momentum, generator state, best-so-far, history).
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from mammoth_core.bundle import Bundle
from mammoth_core.checkpoint import load_states, save_states, states_from_bytes, states_to_bytes
from mammoth_core.exceptions import CheckpointError
from mammoth_core.state import Directive, NetState, init_state
from mammoth_core.train import train

from tests.mammoth_core.helpers import sweep, teacher_data

REPO = Path(__file__).resolve().parents[2]


def _jobs():  # type: ignore[no-untyped-def]
    jobs = sweep(20, 5, [2, 3, 5], seeds=2, max_epochs=60, learning_rate=0.05, patience=30)
    jobs[0] = replace(jobs[0], config=replace(jobs[0].config, max_epochs=35))  # ends after the pause
    jobs[1] = replace(jobs[1], config=replace(jobs[1].config, momentum=0.8))
    return jobs


def assert_identical(a: NetState, b: NetState) -> None:  # noqa: C901
    assert a.net_id == b.net_id
    assert (a.epoch, a.status, a.best_epoch, a.diverged_epoch) == (b.epoch, b.status, b.best_epoch, b.diverged_epoch)
    assert a.best_test_error == b.best_test_error
    assert a.train_error == b.train_error  # floats compared exactly
    assert str(a.test_error) == str(b.test_error)  # NaN-aware exact comparison
    assert str(a.validation_error) == str(b.validation_error) and a.best_validation_error == b.best_validation_error
    for name in ("weights", "biases", "weight_velocity", "bias_velocity", "best_weights", "best_biases"):
        for x, y in zip(getattr(a, name), getattr(b, name)):
            assert torch.equal(x, y), name
    assert torch.equal(a.rng_state, b.rng_state)
    assert (a.input_offset is None) == (b.input_offset is None)
    if a.input_offset is not None and b.input_offset is not None:
        assert torch.equal(a.input_offset, b.input_offset)
    assert (a.dual is None) == (b.dual is None)
    if a.dual is not None and b.dual is not None:
        for name in ("origin_w", "origin_b", "coeff", "velocity", "best_coeff"):
            assert torch.equal(getattr(a.dual, name), getattr(b.dual, name)), name
    assert (a.bf16_sum is None) == (b.bf16_sum is None)
    if a.bf16_sum is not None and b.bf16_sum is not None:
        assert a.bf16_sum.data_hash == b.bf16_sum.data_hash and torch.equal(a.bf16_sum.z, b.bf16_sum.z)


def _pause_at(epoch: int):  # type: ignore[no-untyped-def]
    return lambda report: Directive(pause=True) if report.epoch == epoch else None


@pytest.mark.parametrize("engine", ["primal", "dual"])
def test_resume_in_a_new_process_is_bit_exact(engine: str, tmp_path: Path) -> None:
    data = teacher_data()
    jobs = _jobs()
    uninterrupted = train(jobs, data, engine=engine)

    paused = Bundle([init_state(j) for j in jobs], data, engine=engine).run(on_epoch=_pause_at(19))
    assert all(s.epoch == 20 for s in paused)
    ckpt = save_states(tmp_path / "paused.safetensors", paused)
    out = tmp_path / "resumed.safetensors"
    script = textwrap.dedent(f"""
        import mammoth_core
        from mammoth_core.checkpoint import load_states, save_states
        from mammoth_core.train import train
        from tests.mammoth_core.helpers import teacher_data
        states = load_states({str(ckpt)!r})
        save_states({str(out)!r}, train(states, teacher_data(), engine={engine!r}))
    """)
    subprocess.run([sys.executable, "-c", script], cwd=REPO, check=True, timeout=120)
    resumed = {s.net_id: s for s in load_states(out)}
    for s in uninterrupted:
        assert_identical(s, resumed[s.net_id])


def test_resume_in_process_after_a_checkpoint_callback() -> None:
    data = teacher_data()
    jobs = [replace(j, config=replace(j.config, checkpoint_every=10)) for j in _jobs()]
    snapshots: dict[int, list[NetState]] = {}

    def keep(states: list[NetState]) -> None:
        running = [s for s in states if not s.status.is_finished()]
        snapshots.setdefault(running[0].epoch, []).extend(running)
        assert all(s.status.is_finished() for s in states[len(running):])  # ended nets come last

    uninterrupted = train(jobs, data, engine="dual", on_checkpoint=keep)
    assert sorted(snapshots) == [10, 20, 30, 40, 50]  # none at max_epochs (60): the result holds that state
    assert all(len(v) == 6 for e, v in snapshots.items() if e <= 30)
    for s in snapshots[30]:
        assert s.epoch == 30 and len(s.train_error) == 30  # weights w_30, not yet evaluated
    resumed = {s.net_id: s for s in train(states_from_bytes(states_to_bytes(snapshots[30])), data, engine="dual")}
    assert len(resumed) == 6  # every net was still running at epoch 30
    for s in uninterrupted:
        assert_identical(s, resumed[s.net_id])


@pytest.mark.parametrize("engine", ["primal", "dual"])
def test_bf16_resume_between_recomputations_is_bit_exact(engine: str) -> None:
    """bf16 keeps layer 1's pre-activations as a running sum, recomputed exactly every
    BF16_REFRESH epochs; a net paused in between carries the sum, so it continues bit for bit.
    Resumed from its weights alone it takes another path: the sum is what makes it exact."""
    from mammoth_core.bundle import BF16_REFRESH

    data = teacher_data()
    jobs = _jobs()
    at = BF16_REFRESH + BF16_REFRESH // 2  # between two recomputations
    uninterrupted = train(jobs, data, engine=engine, precision="bf16")
    paused = Bundle([init_state(j) for j in jobs], data, engine=engine, precision="bf16").run(
        on_epoch=_pause_at(at - 1))
    assert all(s.epoch == at and s.bf16_sum is not None for s in paused)
    blob = states_to_bytes(paused)
    resumed = {s.net_id: s for s in train(states_from_bytes(blob), data, engine=engine, precision="bf16")}
    for s in uninterrupted:
        assert_identical(s, resumed[s.net_id])
    weights_only = [replace(s, bf16_sum=None) for s in states_from_bytes(blob)]
    other = {s.net_id: s for s in train(weights_only, data, engine=engine, precision="bf16")}
    assert any(s.train_error != other[s.net_id].train_error for s in uninterrupted)
    at_refresh = Bundle([init_state(j) for j in jobs], data, engine=engine, precision="bf16").run(
        on_epoch=_pause_at(2 * BF16_REFRESH - 1))
    assert all(s.bf16_sum is None for s in at_refresh)  # the weights say it all there
    ended = [s for s in uninterrupted if s.status.is_finished()]
    assert ended and all(s.bf16_sum is None for s in ended)


def test_a_running_sum_that_does_not_fit_its_net_is_refused() -> None:
    data = teacher_data()
    paused = Bundle([init_state(j) for j in _jobs()], data, precision="bf16").run(on_epoch=_pause_at(4))
    s = paused[0]
    assert s.bf16_sum is not None
    bad = replace(s, bf16_sum=replace(s.bf16_sum, z=s.bf16_sum.z[:-1]))
    with pytest.raises(CheckpointError, match="bf16_sum"):
        states_from_bytes(states_to_bytes([bad]))
    nan = replace(s, bf16_sum=replace(s.bf16_sum, z=torch.full_like(s.bf16_sum.z, float("nan"))))
    with pytest.raises(CheckpointError, match="bf16_sum contains NaN"):
        states_from_bytes(states_to_bytes([nan]))


def test_checkpoint_round_trip_and_damage(tmp_path: Path) -> None:
    data = teacher_data()
    states = train(sweep(20, 5, [2, 4], max_epochs=5), data, engine="dual")
    path = save_states(tmp_path / "c.safetensors", states)
    for a, b in zip(states, load_states(path)):
        assert_identical(a, b)
    blob = path.read_bytes()
    (tmp_path / "trunc").write_bytes(blob[: len(blob) // 2])
    with pytest.raises(CheckpointError, match="trunc"):
        load_states(tmp_path / "trunc")
    (tmp_path / "junk").write_bytes(b"\x00" * 64)
    with pytest.raises(CheckpointError):
        load_states(tmp_path / "junk")
    with pytest.raises(CheckpointError, match="cannot read"):
        load_states(tmp_path / "missing")
    bad = states[0]
    bad_state = replace(bad, weights=[bad.weights[0][:, :3], *bad.weights[1:]])
    with pytest.raises(CheckpointError, match=r"weights\[0\] has shape"):
        states_from_bytes(states_to_bytes([bad_state]))
    nan_best = replace(bad, best_weights=[torch.full_like(bad.best_weights[0], float("nan")), *bad.best_weights[1:]])
    with pytest.raises(CheckpointError, match="NaN"):
        states_from_bytes(states_to_bytes([nan_best]))


def test_checkpoints_are_safetensors_that_the_library_reads_and_writes_alike() -> None:
    """Blobs are laid out by our own writer and read by our own reader (the library's per-tensor
    overhead was most of a bundle's checkpoint time): safetensors reads what we write, tensor for
    tensor, and we read what it writes; bfloat16 included."""
    from safetensors.torch import load as torch_load
    from safetensors.torch import save as torch_save

    from mammoth_core import checkpoint as C

    states = train(sweep(20, 5, [2, 4], max_epochs=5), teacher_data(), engine="dual")
    blob = states_to_bytes(states)
    header = C.json.loads(blob[8 : 8 + int.from_bytes(blob[:8], "little")])
    by_torch = torch_save(torch_load(blob), metadata=header["__metadata__"])  # the torch way, same tensors
    for a, b in zip(states_from_bytes(by_torch), states):
        assert_identical(a, b)
    assert torch_load(blob).keys() == torch_load(by_torch).keys()
    assert all(torch.equal(x, torch_load(by_torch)[k]) for k, x in torch_load(blob).items())
    loaded = states_from_bytes(blob)
    loaded[0].weights[0].add_(1.0)  # a loaded tensor is the caller's own, writable
    assert not torch.equal(loaded[0].weights[0], states[0].weights[0])
    half = replace(states[0], weights=[w.to(torch.bfloat16) for w in states[0].weights])
    (back,) = states_from_bytes(states_to_bytes([half]))  # numpy has no bfloat16: its bits cross
    assert back.weights[0].dtype == torch.bfloat16 and torch.equal(back.weights[0], half.weights[0])
    assert torch.equal(torch_load(states_to_bytes([half]))["0.weights.0"], half.weights[0])


def test_a_checkpoint_summary_is_its_states_bookkeeping_read_without_torch() -> None:
    from mammoth_core.summary import summaries_from_bytes

    states = train(sweep(20, 5, [2, 4], max_epochs=6, patience=2), teacher_data(), engine="dual")
    blob = states_to_bytes(states)
    for s, r in zip(states, summaries_from_bytes(blob)):
        assert (r.net_id, r.spec, r.epoch, r.best_epoch, r.status, r.diverged_epoch) == \
            (s.net_id, s.spec, s.epoch, s.best_epoch, s.status, s.diverged_epoch)
        assert r.best_test_error == s.best_test_error and r.weight_adjustments == s.weight_adjustments
        assert r.train_error == s.train_error and str(r.test_error) == str(s.test_error)
    code = ("import sys; from mammoth_core.summary import summaries_from_bytes as f; "
            "print(len(f(sys.stdin.buffer.read())), 'torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], input=blob, capture_output=True, cwd=REPO, check=True)
    assert out.stdout.split() == [str(len(states)).encode(), b"False"]


def test_checkpoint_holds_no_code() -> None:
    """The format is safetensors: a JSON header and raw tensor bytes (nothing to unpickle)."""
    blob = states_to_bytes(train(sweep(20, 5, [2], max_epochs=2), teacher_data()))
    assert b"__reduce__" not in blob and b"\x80\x04" not in blob[:16]
    header_len = int.from_bytes(blob[:8], "little")
    assert blob[8:9] == b"{" and blob[8 + header_len - 1 : 8 + header_len] in (b"}", b" ")
