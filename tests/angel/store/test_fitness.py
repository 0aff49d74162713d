"""The columnar fitness table: fast for ten thousand nets, and torn tails cost one block at most."""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from angel.events import Fitness
from angel.exceptions import StoreError
from angel.store import FileRunStore, FitnessTable
from angel.store._fitness import FitnessWriter, read_fitness, read_fitness_segment


def synthetic(nets: int, epochs: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    train = rng.random((nets, epochs))
    test = rng.random((nets, epochs))
    test[:, 1::2] = np.nan  # test set evaluated every other epoch
    return train, test


def test_ten_thousand_nets_by_a_hundred_epochs_round_trip(tmp_path: Path) -> None:
    nets, epochs, bundle = 10_000, 100, 100
    train, test = synthetic(nets, epochs)
    ids = [f"fenn-{i:05d}" for i in range(nets)]
    conn = np.arange(nets, dtype=np.int64) * 7 + 11
    path = tmp_path / "fitness-0001.bin"
    t0 = time.perf_counter()
    w = FitnessWriter(path, 1)
    seq = 0
    for b in range(0, nets, bundle):  # one block per bundle per epoch, as the fitness events come
        members = ids[b : b + bundle]
        for ep in range(epochs):
            seq += 1
            w.append(seq, members, np.full(bundle, ep + 1), train[b : b + bundle, ep], test[b : b + bundle, ep],
                     conn[b : b + bundle] * (ep + 1))
    w.close()
    t_write = time.perf_counter() - t0
    t0 = time.perf_counter()
    table = read_fitness([path])
    t_read = time.perf_counter() - t0
    size = path.stat().st_size
    print(f"\nfitness table {nets} nets x {epochs} epochs: write {t_write:.2f} s, read {t_read:.2f} s, "
          f"{size / 1e6:.1f} MB ({size / (nets * epochs):.1f} B/row)")
    assert len(table) == nets and table.rows == nets * epochs
    for i in (0, 1, 4_321, nets - 1):
        c = table.curve(ids[i])
        assert list(c.epochs) == list(range(1, epochs + 1))
        np.testing.assert_array_equal(c.train_error, train[i])
        np.testing.assert_array_equal(c.test_error, test[i])
        np.testing.assert_array_equal(c.weight_adjustments, conn[i] * np.arange(1, epochs + 1))
    surface = table.matrix("test_error")
    assert surface.shape == (nets, epochs + 1)
    np.testing.assert_array_equal(surface[:, 1:], test[[table.index(n) for n in ids]])
    assert table.curve(ids[7]).best() == (int(np.nanargmin(test[7])) + 1, float(np.nanmin(test[7])))


def test_duplicates_keep_the_last_row_and_segments_merge(tmp_path: Path) -> None:
    a = FitnessWriter(tmp_path / "fitness-0001.bin", 1)
    a.append(1, ["x", "y"], [1, 1], [1.0, 2.0], [None, None], [3, 6])
    a.append(2, ["x", "y"], [2, 2], [0.9, 1.9], [0.5, 0.6], [6, 12])
    a.close()
    b = FitnessWriter(tmp_path / "fitness-0002.bin", 2)  # the net resumed from epoch 1 elsewhere
    b.append(1, ["y", "z"], [2, 1], [1.8, 5.0], [0.55, None], [12, 4])
    b.close()
    t = read_fitness([tmp_path / "fitness-0001.bin", tmp_path / "fitness-0002.bin"])
    assert t.net_ids == ("x", "y", "z") and t.rows == 5
    y = t.curve("y")
    assert list(y.epochs) == [1, 2] and list(y.train_error) == [2.0, 1.8] and y.test_error[1] == 0.55
    assert np.isnan(t.curve("z").test_error[0])
    with pytest.raises(StoreError, match="no fitness rows"):
        t.curve("w")
    assert FitnessTable.empty().rows == 0 and read_fitness([]).rows == 0


@pytest.fixture(scope="module")
def fitness_blob(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    path = tmp_path_factory.mktemp("fit") / "fitness-0001.bin"
    w = FitnessWriter(path, 1)
    for k in range(12):
        ids = [f"n{j}" for j in range(k % 4, k % 4 + 5)]  # new names now and then
        w.append(k + 1, ids, [k] * 5, [k + j / 10 for j in range(5)], [None] * 5, [k * 10] * 5)
    w.close()
    return path.read_bytes()


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_a_torn_fitness_segment_loses_at_most_the_block_being_written(fitness_blob: bytes, data: st.DataObject) -> None:
    d = Path(tempfile.mkdtemp())
    try:
        full = d / "full.bin"
        full.write_bytes(fitness_blob)
        whole = read_fitness_segment(full)
        cut = data.draw(st.integers(0, len(fitness_blob)), label="cut")
        garbage = data.draw(st.binary(max_size=64), label="garbage")
        torn = d / "torn.bin"
        blob = fitness_blob[:cut] + garbage
        torn.write_bytes(blob)
        seg = read_fitness_segment(torn)  # never raises
        # the blocks whole in the torn file: those before the cut, and one the "garbage" happened to
        # complete with exactly its missing bytes (a zero byte where the block ended in one)
        k = sum(1 for e in whole.block_ends if e <= cut or (e <= len(blob) and blob[:e] == fitness_blob[:e]))
        assert seg.seqs == list(range(1, k + 1))  # other garbage cannot complete a block: each has a crc32
        table = read_fitness([torn])
        assert table.rows == 5 * k
        np.testing.assert_array_equal(np.sort(table.train_error), np.sort(whole.train_error[: 5 * k]))
    finally:
        shutil.rmtree(d)


def test_store_fitness_events_to_table(fs_store: FileRunStore) -> None:
    """End to end at full size: 10,000 fitness events (MCAP log + table), then the table."""
    nets, epochs, bundle = 10_000, 100, 100
    train, test = synthetic(nets, epochs, seed=1)
    ids = [f"n{i}" for i in range(nets)]
    t0 = time.perf_counter()
    with fs_store.create("r1", "x") as run:
        for b in range(0, nets, bundle):
            for ep in range(epochs):
                run.log(Fitness(run_id="r1", bundle_id=f"b{b}", net_ids=ids[b : b + bundle], epochs=[ep + 1] * bundle,
                                train_error=train[b : b + bundle, ep].tolist(), test_error=test[b : b + bundle, ep].tolist(),
                                weight_adjustments=[ep + 1] * bundle))
    t_write = time.perf_counter() - t0
    t0 = time.perf_counter()
    table = fs_store.fitness("r1")
    t_read = time.perf_counter() - t0
    print(f"\nstore: {nets * epochs // bundle} fitness events ({nets} nets x {epochs} epochs) logged in {t_write:.2f} s, "
          f"table read in {t_read:.3f} s")
    assert table.rows == nets * epochs
    np.testing.assert_array_equal(table.matrix("train_error")[:, 1:], train)
    np.testing.assert_array_equal(table.matrix("test_error")[:, 1:], test)


def test_validation_errors_ride_in_their_own_blocks_and_older_rows_read_as_none(fs_store: FileRunStore,
                                                                                 tmp_path: Path) -> None:
    """Nets whose data has a validation set log their validation curve; a run mixing them with nets
    without (or a segment written before validation sets) reads NaN for the latter, and a rebuilt
    table equals the one written live."""
    with fs_store.create("r1", "x") as run:
        run.log(Fitness(run_id="r1", bundle_id="b0", net_ids=["plain"], epochs=[0], train_error=[3.0],
                        test_error=[2.0], weight_adjustments=[0]))
        for ep, (te, va) in enumerate([(2.0, 3.0), (1.0, 2.5), (1.5, 1.0)]):
            run.log(Fitness(run_id="r1", bundle_id="b1", net_ids=["v"], epochs=[ep], train_error=[4.0],
                            test_error=[te], weight_adjustments=[ep], validation_error=[va]))
        run.log(Fitness(run_id="r1", bundle_id="b1", net_ids=["v"], epochs=[3], train_error=[4.0],
                        test_error=[None], weight_adjustments=[3], validation_error=[None]))
    table = fs_store.fitness("r1")
    plain, v = table.curve("plain"), table.curve("v")
    assert plain.validation_error is None and plain.selected_on == "test" and plain.best() == (0, 2.0)
    assert v.selected_on == "validation" and v.validation_error is not None
    assert list(v.validation_error[:3]) == [3.0, 2.5, 1.0] and np.isnan(v.validation_error[3])
    assert v.selection() == (2, 1.0) and v.best() == (2, 1.5)  # picked by validation, measured on test
    assert np.isnan(table.matrix("validation_error")[0]).all()
    before = table
    fs_store.rebuild_fitness("r1")
    after = fs_store.fitness("r1")
    for col in ("train_error", "test_error", "validation_error"):
        np.testing.assert_array_equal(before.matrix(col), after.matrix(col))
    # a segment of plain rows only (as before validation sets existed) has no validation column
    w = FitnessWriter(tmp_path / "fitness-0001.bin", 1)
    w.append(1, ["a"], [0], [1.0], [0.5], [0])
    w.close()
    old = read_fitness([tmp_path / "fitness-0001.bin"])
    assert old.validation_error is None and old.curve("a").validation_error is None


def test_fitness_routines_curves_ride_in_their_own_blocks(fs_store: FileRunStore, tmp_path: Path) -> None:
    """A routine's curve is a block after its rows: read back by net, NaN for rows without one, the
    same after a rebuild from the log; a torn curve block loses that curve's values only."""
    with fs_store.create("r1", "x") as run:
        run.log(Fitness(run_id="r1", bundle_id="b0", net_ids=["plain", "plain"], epochs=[0, 1], train_error=[3.0, 2.0],
                        test_error=[2.0, 1.0], weight_adjustments=[0, 1]))
        run.log(Fitness(run_id="r1", bundle_id="b1", net_ids=["c", "c", "d"], epochs=[0, 1, 0],
                        train_error=[4.0, 3.0, 5.0], test_error=[2.0, None, 2.5], weight_adjustments=[0, 1, 0],
                        curves={"classification_error:test": [40.0, None, 55.0], "sse:test": [1.5, None, 1.7]}))
    table = fs_store.fitness("r1")
    c, d, plain = table.curve("c"), table.curve("d"), table.curve("plain")
    ce = c.routine("classification_error", "test")
    assert ce is not None and ce[0] == 40.0 and np.isnan(ce[1])
    assert d.curves["sse:test"].tolist() == [1.7]
    assert plain.curves == {} and plain.routine("classification_error") is None
    np.testing.assert_array_equal(plain.routine("sse"), plain.test_error)  # the error itself, where no sse curve
    assert table.matrix("classification_error:test")[table.index("d"), 0] == 55.0
    fs_store.rebuild_fitness("r1")
    again = fs_store.fitness("r1")
    np.testing.assert_array_equal(again.matrix("classification_error:test"), table.matrix("classification_error:test"))
    # a torn last block (its second curve): rows and the first curve stay
    seg = next((fs_store.root / "r1").glob("fitness-*.bin"))
    blob = seg.read_bytes()
    torn = tmp_path / "fitness-0000.bin"
    torn.write_bytes(blob[:-20])
    read = read_fitness_segment(torn)
    assert read.problem is not None and "torn" in read.problem
    assert len(read.epoch) == 5 and "classification_error:test" in read.curves and "sse:test" not in read.curves
