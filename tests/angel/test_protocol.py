"""Messages are checked whole on receipt: what a well-formed lie cannot get past the models."""

from __future__ import annotations

import json

import pytest

from angel import protocol as P


def _fitness(**kw: object) -> bytes:
    base = {"kind": "fitness", "event_id": "e", "sent": 1.0, "run_id": "r-1", "job_id": "r-1.b-2~3",
            "worker_id": "w1", "epoch": 5, "net_ids": ["s/4-2-1/lr0.1/r0", "s/4-3-1/lr0.1/r0"], "epochs": [5, 5],
            "train_error": [1.0, 2.0], "test_error": [1.5, 2.5]}
    return json.dumps({**base, **kw}).encode()


def test_a_well_formed_fitness_message_parses() -> None:
    f = P.parse(P.FitnessReport, _fitness())
    assert isinstance(f, P.FitnessReport) and f.test_error == [1.5, 2.5]
    assert P.parse(P.FitnessReport, _fitness(test_error=None)).test_error is None  # type: ignore[attr-defined]


@pytest.mark.parametrize("change", [
    {"epochs": [5]},  # shorter than net_ids: an IndexError in the coordinator once
    {"train_error": [1.0]},
    {"test_error": [1.0, 2.0, 3.0]},
    {"net_ids": ["a", "a"], "epochs": [1, 1], "train_error": [1, 1], "test_error": [1, 1]},
    {"net_ids": []}, {"epochs": [-1, 5]}, {"train_error": [-1.0, 1.0]}, {"test_error": ["NaN", 1.0]},
    {"ended": [["not-in-net-ids", "finished"]]},
    {"worker_id": "*"}, {"worker_id": "w/1"}, {"job_id": "no-attempt"}, {"job_id": "a/b~1"}, {"run_id": ".hidden"},
])
def test_inconsistent_fitness_is_refused_whole(change: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        P.parse(P.FitnessReport, _fitness(**change))


def _status(**kw: object) -> bytes:
    base = {"kind": "worker_status", "event_id": "e", "sent": 1.0, "worker_id": "w1", "host": "h", "pid": 1,
            "slots": 1, "speed": 1e6, "available": True}
    return json.dumps({**base, **kw}).encode()


@pytest.mark.parametrize("change", [
    {"speed": 0}, {"speed": -5.0}, {"speed": "Infinity"}, {"speed": "NaN"},  # the Executor divides by it
    {"worker_id": "*"}, {"worker_id": ""}, {"worker_id": "-x"}, {"worker_id": "x" * 200},
    {"slots": 0}, {"slots": 100_000}, {"pid": -1},
    {"cached_data": ["not-a-hash"]},
    {"jobs": [{"job_id": "j", "run_id": "r", "pid": 1, "epoch": 0, "nets": 1, "started": 0.0}]},
])
def test_worker_statuses_that_would_mislead_are_refused(change: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        P.parse(P.WorkerStatus, _status(**change))


def test_free_text_is_cut_not_refused() -> None:
    st = P.parse(P.WorkerStatus, _status(reason="x" * 3_000_000, host="h" * 5000))
    assert isinstance(st, P.WorkerStatus)
    assert len(st.reason) == P.MAX_TEXT and st.reason.endswith("…") and len(st.host) == P.MAX_TEXT
    failed = P.JobFailed(run_id="r", job_id="r.b~1", worker_id="w", reason="y" * 5000)
    assert len(failed.reason) == P.MAX_TEXT


def test_keys_are_read_back_only_when_every_part_is_well_formed() -> None:
    assert P.key_worker("angel/worker/w1/status", "angel/worker", "/status") == "w1"
    assert P.key_worker("angel/worker/*/status", "angel/worker", "/status") is None
    assert P.key_worker("angel/worker/a/b/status", "angel/worker", "/status") is None
    assert P.key_worker("angel/coord/report/w1", "angel/coord/report") == "w1"
    assert P.key_trainer("angel/alive/trainer/w1/r.b~3", "angel/alive/trainer") == ("w1", "r.b~3")
    assert P.key_trainer("angel/alive/trainer/w1/x/r.b~3", "angel/alive/trainer") is None
    assert P.key_trainer("angel/fitness/w1/nojob", "angel/fitness") is None
    h = "ab" * 32
    assert P.key_hash(f"angel/coord/data/{h}", "angel/coord/data") == h
    assert P.key_hash("angel/coord/data/" + "a" * 300, "angel/coord/data") is None
    assert P.key_hash(f"angel/coord/data/x/{h}", "angel/coord/data") is None
    assert P.key_ckpt(P.coord_ckpt("run-1", h)) == ("run-1", h)
    assert P.key_ckpt(f"angel/coord/ckpt/{h}") is None and P.key_ckpt(f"angel/coord/ckpt/../{h}") is None


def test_an_assign_names_a_checkpoint_by_hash_only() -> None:
    data = P.DataRef(hash="0" * 64, n_inputs=4, n_outputs=1)
    net = P.NetJobSpec(net_id="s/4-2-1/lr0.1/r0", layers=[4, 2, 1], activations=["sigmoid", "sigmoid"], seed=1,
                       config={"max_epochs": 10})
    P.Assign(run_id="r-1", job_id="r-1.b~0", nets=[net], data=data, resume="f" * 64)
    with pytest.raises(ValueError):
        P.Assign(run_id="r-1", job_id="r-1.b~0", nets=[net], data=data, resume="../../etc/passwd")


def test_module_keys_and_the_orders_between_monitor_and_executor() -> None:
    assert P.key_module(P.alive_module("executor", "0179-42")) == ("executor", "0179-42")
    for bad in ("angel/alive/module/executor", "angel/alive/module/executor/a/b", "angel/alive/module/*/x",
                "angel/alive/worker/executor/x"):
        assert P.key_module(bad) is None, bad
    orders = P.ExecutorOrders(orders=[P.Order(op="enqueue", job="run-1.edges-abc", work=10.0, front=True),
                                      P.Order(op="refused", job="run-1.edges-abc", worker="w1", busy=True)])
    assert P.parse(P.ExecutorOrders, orders.model_dump_json().encode()) == orders
    for bad_order in ({"op": "enqueue", "job": "a/b"}, {"op": "enqueue", "job": "x", "work": -1},
                      {"op": "explode", "job": "x"}, {"op": "adopt", "job": "x", "worker": "w/1"}):
        with pytest.raises(ValueError):
            P.Order.model_validate(bad_order)
    with pytest.raises(ValueError):
        P.ExecutorDecisions.model_validate({"executor": "e", "decisions": [{"op": "place", "worker": "*"}]})
