# Reusing a FeNN trained in an earlier run, as the thesis reused the additive test's range FeNN
# at Site 2 (7.6.2.1): only the colour FeNN and the Task Net train here. The reused net's
# layers come from its net id (or give spec: 1024-7-11); its inputs are read from this
# Task Net's data set.
name: reuse_fenn

data:
  site2:
    generate: {scenario: conflicting_site2, exemplars: 1000, seed: 0}
  vegetation:
    generate: {scenario: fenn_vegetation, exemplars: 1000, seed: 2}

stages:
  colour_fenn:
    kind: fenn
    data: vegetation
    inputs: [colour]
    hidden: {from: 1, to: 12}
    repeats: 3
    # the thesis's default rate, 0.002, leaves these nets at the constant output for 800 epochs
    # (test error 0.99 of the mean target's); at 0.02 they reach 0.35 (tests/angel/test_examples_learn.py)
    train: {max_epochs: 800, patience: 300, learning_rate: 0.02}
    fitness: [sse, steering_deviation]

  task:
    kind: tasknet
    data: site2
    fenns:
      - reuse: {run: additive-2024-05-01, net: obstacle_fenn/1024-7-11/lr0.002/r1, inputs: [range]}
      - colour_fenn
    hidden: {from: 1, to: 12}
    repeats: 3
    train: {max_epochs: 1000, patience: 300}
    fitness: [sse, steering_deviation]
