# Simulated conflicting obstacles, experiment #2 (thesis 7.6.2.9): Site 2's task on layouts of
# 20-50 randomly placed mounds, redrawn every 100-500 cycles. ANGEL found: monolith 6 hidden /
# 2000 epochs, colour FeNN 6 / 600, range FeNN 9 / 250, Task Net 10 / 2300. The thesis prints
# 22,320,000 and 3,900,600 weight adjustments; from the architectures: 1924-6-11 x 2000 =
# 23,220,000, and 900-6-11 x 600 + 15-10-11 x 2300 = 3,279,600 + 598,000 = 3,877,600.
name: conflicting_random

data:
  random_layouts:
    generate: {scenario: conflicting_random, exemplars: 1000, seed: 0}  # "1000 Exemplars each"
  dirt:
    generate: {scenario: fenn_dirt, exemplars: 1000, seed: 1}
  vegetation:
    generate: {scenario: fenn_vegetation, exemplars: 1000, seed: 2}

stages:
  monolith:
    kind: monolith
    data: random_layouts
    hidden: {from: 1, to: 12}
    repeats: 3
    train: &train
      max_epochs: 3000            # peak at 2000 epochs
      learning_rate: 0.002
      momentum: 0.5
      patience: 500
      checkpoint_every: 50
    fitness: [sse, steering_deviation]

  colour_fenn:
    kind: fenn
    data: vegetation
    inputs: [colour]
    hidden: {from: 1, to: 12}
    repeats: 3
    train: {<<: *train, max_epochs: 1000}   # peak at 600 epochs, the slower FeNN here
    fitness: [sse, steering_deviation]

  range_fenn:
    kind: fenn
    data: dirt
    inputs: [range]
    hidden: {from: 1, to: 12}
    repeats: 3
    train: {<<: *train, max_epochs: 1000}   # peak at 250 epochs
    fitness: [sse, steering_deviation]

  task:
    kind: tasknet
    data: random_layouts
    fenns: [range_fenn, colour_fenn]        # 9 + 6 = 15 inputs in the thesis
    hidden: {from: 1, to: 12}
    repeats: 3
    train: {<<: *train, max_epochs: 3000}   # peak at 2300 epochs
    fitness: [sse, steering_deviation]
