# The smallest useful descriptor: one data set, one stage, everything else default
# (grid search, 1 repeat, 1000 epochs, momentum 0.5, fitness sse). The learning rate is set:
# at the thesis's default, 0.002, these nets stay at the constant output for 1000 epochs.
data:
  edges:
    generate: {scenario: edges}   # 1000 + 1000 built-in edge images, seed 0

stages:
  edges:
    kind: plain
    data: edges
    hidden: [2, 4, 8]
    train: {learning_rate: 0.1}
