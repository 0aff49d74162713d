# The smallest useful descriptor: one data set, one stage, everything else default
# (grid search, 1 repeat, 1000 epochs, learning rate 0.002, momentum 0.5, fitness sse).
data:
  edges:
    generate: {scenario: edges}   # 1000 + 1000 built-in edge images, seed 0

stages:
  edges:
    kind: plain
    data: edges
    hidden: [2, 4, 8]
