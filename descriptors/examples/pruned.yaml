# A search that spends less: the edge detector's sweep (1-12 hidden units x 3 repeats) with the
# Monitor pruning poor sizes early. Each point's 3 repeats are judged together on their mean best
# test error (winners.by: consistent, the default), so one unlucky seed does not end a good size.
# asha: at epoch 100 (min_epochs, the default max_epochs // 10) the best third of the points go
# on, at epoch 300 the best third of those, at 900 the best third again; the rest end "pruned",
# keeping their curves and best weights. `angel plan` shows the least and the most this can cost;
# `angel report` what it did cost against every net trained to the end.
name: pruned_edges

data:
  edges:
    generate: {scenario: edges}   # 1000 + 1000 built-in edge images, seed 0

stages:
  edges:
    kind: plain
    data: edges
    hidden: {from: 1, to: 12}
    repeats: 3
    pruner: asha                  # short for {kind: asha, min_epochs: 100, eta: 3}
    train: {learning_rate: 0.1}   # 1000 epochs (the default)
