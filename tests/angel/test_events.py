"""The event models: every kind round-trips through JSON, garbage is rejected with a clear error,
and each kind's JSON schema is self-contained for MCAP tools."""

from __future__ import annotations

import json
import math
from typing import get_args

import pytest
from pydantic import ValidationError

import angel.events as ev
from angel.events import (
    EVENT_TYPES,
    ChosenNet,
    Fitness,
    NetCheckpointed,
    NetDiverged,
    NetFailed,
    NetFinished,
    NetMoved,
    NetQueued,
    NetRestarted,
    NetResult,
    NetsChosen,
    NetSpec,
    NetStarted,
    NetStopped,
    RunCreated,
    RunFinished,
    RunResumed,
    SegmentRepair,
    event_schema,
    kind_of,
    parse_event,
)
from angel.exceptions import StoreError

R = "run-1"
SHA = "0" * 64


def one_of_each() -> list[ev.Event]:
    ids = ["n1", "n2"]
    return [
        RunCreated(run_id=R, descriptor_file="descriptor.yaml", descriptor_sha256=SHA, host="h", pid=1, segment=1),
        RunResumed(run_id=R, host="h", pid=2, segment=2, repaired=[SegmentRepair(file="events-0001.mcap", kept_messages=3, dropped_bytes=17, reason="torn")]),
        RunFinished(run_id=R, reason="all nets done"),
        NetsChosen(run_id=R, chooser="grid", nets=[
            ChosenNet(net_id="n1", spec=NetSpec(layers=[1924, 7, 11]), seed=3, stage=0, hyperparameters={"lr": 0.002, "momentum": 0.5, "kind": "monolith", "fast": True, "x": None}),
            ChosenNet(net_id="n2", spec=NetSpec(layers=[12, 7, 11], activations=["tanh", "sigmoid"]), seed=4, stage=1, parents=["n1"]),
        ]),
        NetQueued(run_id=R, net_ids=ids),
        NetStarted(run_id=R, net_ids=ids, bundle_id="b1", worker_id="ws-12", from_epoch=[0, 40], checkpoint="checkpoints/b1.safetensors"),
        Fitness(run_id=R, net_ids=ids, bundle_id="b1", epochs=[41, 41], train_error=[1.5, 2.25], test_error=[None, 3.0], weight_adjustments=[13545 * 41, 161 * 41]),
        NetCheckpointed(run_id=R, net_ids=ids, bundle_id="b1", purpose="snapshot", file="checkpoints/x.safetensors", epochs=[41, 41], sha256=SHA, size=100),
        NetMoved(run_id=R, net_ids=ids, bundle_id="b1", from_worker="slow", to_worker="fast", reason="faster machine free"),
        NetStopped(run_id=R, net_ids=["n1"], reason="patience", by="monitor", epochs=[90]),
        NetFinished(run_id=R, results=[NetResult(net_id="n1", outcome="stopped", epochs=90, best_epoch=60, best_test_error=0.5, weight_adjustments=13545 * 90, best_checkpoint="checkpoints/best.safetensors")]),
        NetFailed(run_id=R, net_ids=["n2"], reason="Trainer exited with signal 9 after epoch 41", epoch=41, worker_id="ws-12", bundle_id="b1", details={"signal": 9}),
        NetRestarted(run_id=R, net_ids=["n2"], reason="angel restart", by="user", checkpoint="checkpoints/x.safetensors"),
        NetDiverged(run_id=R, net_ids=["n2"], epochs=[50], values=["nan"]),
        ev.NetJudged(run_id=R, net_ids=["n1", "n2"], epochs=[30, 30], values=[0.25, None]),
    ]


def test_every_kind_is_covered_once() -> None:
    events = one_of_each()
    assert sorted(e.kind for e in events) == sorted(kind_of(t) for t in EVENT_TYPES)
    assert len({kind_of(t) for t in EVENT_TYPES}) == len(EVENT_TYPES)
    union_members = get_args(get_args(ev.Event)[0])
    assert set(union_members) == set(EVENT_TYPES)


@pytest.mark.parametrize("event", one_of_each(), ids=lambda e: e.kind)
def test_round_trip_through_json(event: ev.Event) -> None:
    data = event.model_dump_json().encode()
    back = parse_event(data)
    assert back == event
    assert type(back) is type(event)
    assert json.loads(data)["kind"] == event.kind


def test_every_event_has_an_id_run_and_time() -> None:
    a, b = NetQueued(run_id=R, net_ids=["n"]), NetQueued(run_id=R, net_ids=["n"])
    assert a.event_id != b.event_id and len(a.event_id) >= 16
    assert a.time_ns > 1_600_000_000 * 10**9
    for t in EVENT_TYPES:
        assert {"kind", "event_id", "run_id", "time_ns"} <= set(t.model_fields)
        assert t.model_config.get("extra") == "forbid"


@pytest.mark.parametrize(
    ("data", "words"),
    [
        (b"", "Invalid JSON"),
        (b"\xff\xfe garbage", "Invalid JSON"),
        (b"[1, 2]", "object"),
        (b"{}", "kind"),
        (b'{"kind": "net_exploded", "run_id": "r"}', "net_exploded"),
        (b'{"kind": "net_queued", "run_id": "r", "net_ids": ["a"], "colour": "red"}', "colour"),
        (b'{"kind": "net_queued", "run_id": "r", "net_ids": []}', "net_ids"),
        (b'{"kind": "fitness", "run_id": "r", "bundle_id": "b", "net_ids": ["a", "b"], "epochs": [1], "train_error": [1, 2], "test_error": [1, 2], "weight_adjustments": [1, 2]}', "epochs has 1 entries for 2"),
        (b'{"kind": "run_created", "run_id": "../etc", "descriptor_file": "d", "descriptor_sha256": "x", "host": "h", "pid": 1, "segment": 1}', "run_id"),
    ],
)
def test_garbage_is_rejected_with_a_clear_error(data: bytes, words: str) -> None:
    with pytest.raises(StoreError) as info:
        parse_event(data)
    assert str(info.value).startswith("not a valid event: ")
    assert words in str(info.value)


def test_fitness_batches_and_non_finite_errors() -> None:
    f = Fitness(run_id=R, bundle_id="b", net_ids=["a", "b", "c"], epochs=[3, 3, 3],
                train_error=[0.5, math.nan, math.inf], test_error=[None, 1.0, -math.inf], weight_adjustments=[1, 2, 3])
    assert f.train_error == [0.5, None, None] and f.test_error == [None, 1.0, None]
    assert parse_event(f.model_dump_json()) == f  # live and replayed agree (JSON has no NaN)
    with pytest.raises(ValidationError):
        Fitness(run_id=R, bundle_id="b", net_ids=["a"], epochs=[1, 2], train_error=[1.0], test_error=[1.0], weight_adjustments=[1])
    with pytest.raises(ValidationError):
        NetStarted(run_id=R, net_ids=["a", "b"], bundle_id="b", worker_id="w", from_epoch=[0])


def test_specs_and_ids_are_checked() -> None:
    assert NetSpec(layers=[1924, 7, 11]).connections == 13_545
    with pytest.raises(ValidationError):
        NetSpec(layers=[5])
    with pytest.raises(ValidationError):
        NetSpec(layers=[5, 2, 1], activations=["tanh"])
    with pytest.raises(ValidationError):
        NetQueued(run_id="has space", net_ids=["a"])
    with pytest.raises(ValidationError):
        NetQueued(run_id=R, net_ids=["a b"])
    with pytest.raises(ValidationError):
        NetStopped(run_id=R, net_ids=["a"], reason="bored", by="me", epochs=[1])  # type: ignore[arg-type]


def test_schemas_are_self_contained_json_schema() -> None:
    for t in EVENT_TYPES:
        schema = event_schema(t)
        text = json.dumps(schema)
        assert "$ref" not in text and "$defs" not in text
        assert schema["type"] == "object" and schema["additionalProperties"] is False
        assert schema["properties"]["kind"]["const"] == kind_of(t)
    chosen = event_schema(NetsChosen)["properties"]["nets"]["items"]
    assert chosen["properties"]["spec"]["properties"]["layers"]["type"] == "array"


def test_exports() -> None:
    assert set(ev.__all__) <= set(dir(ev))
    for t in EVENT_TYPES:
        assert t.__name__ in ev.__all__
