"""The per-net PyTorch loop the search peers drive (Optuna's TPE + median in ``search.py``, Ray
Tune's ASHA in ``ray_peer.py``): one ``nn.Module`` and ``torch.optim.SGD`` per net
(:func:`mammoth_core.reference.plain_net`: sigmoid MLP, summed squared error, 1/sqrt(fan_in)
steps, momentum), the way a user would write it without ANGEL. Needs only mammoth_core and torch,
so it runs in a Python that has Ray but not ANGEL's other dependencies."""

from __future__ import annotations

import math
from collections.abc import Iterator

import torch

from mammoth_core.data.dataset import Dataset
from mammoth_core.reference import plain_net
from mammoth_core.sim.data import make_dataset
from mammoth_core.spec import MLPSpec
from mammoth_core.state import NetJob, TrainConfig

__all__ = ["peer_data", "peer_job", "per_net_epochs"]


def peer_data(scenario: str, exemplars: int, inputs: str = "") -> Dataset:
    """The workload's data set: a simulator scenario, one modality of it where ``inputs`` names one."""
    data = make_dataset(scenario, exemplars=exemplars, seed=0)
    return data.select([inputs]) if inputs else data


def peer_job(net_id: str, data: Dataset, hidden: int, seed: int, epochs: int) -> NetJob:
    return NetJob(net_id, MLPSpec((data.n_inputs, hidden, data.n_outputs)), seed=seed,
                  config=TrainConfig(max_epochs=epochs, learning_rate=0.002, momentum=0.5))


def per_net_epochs(job: NetJob, data: Dataset) -> Iterator[tuple[int, float, int]]:
    """Train one net, epoch by epoch: after each step, (epochs trained, its best test SSE so far,
    epochs since that improved). The test error is taken of the weights before the step."""
    _, model, opt = plain_net(job)
    xtr, ttr, xte, tte = data.train_inputs, data.train_targets, data.test_inputs, data.test_targets
    best, since = math.inf, 0
    for epoch in range(1, job.config.max_epochs + 1):
        opt.zero_grad()
        loss = 0.5 * ((model(xtr) - ttr) ** 2).sum()
        with torch.no_grad():
            test = float(((model(xte) - tte) ** 2).sum())
        best, since = (test, 0) if test < best else (best, since + 1)
        loss.backward()
        opt.step()
        yield epoch, best, since
