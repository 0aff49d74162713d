# Additive obstacles (thesis 7.6.1): avoid solid mounds (seen in range) and vegetation (seen only
# in colour) alike. Obstacle FeNN and vegetation FeNN, each from its own world, then the Task Net
# and the monolith on the task's data. The thesis used 7 hidden units everywhere, 500 epochs for
# the FeNNs and 750 for the monolith and Task Net (7.6.1.5: 3,743,250 MAMMOTH weight adjustments;
# the printed monolith figure, 10,587,500, is 1924-7-11 x 750 = 10,158,750 from the architecture)
# -- not searched then for lack of field time, so here ANGEL searches.
name: additive

data:
  additive:
    generate: {scenario: additive, exemplars: 1000, seed: 0}   # "1000 Exemplars each for Monolith, FeNNs, & Task Net"
  dirt:
    generate: {scenario: fenn_dirt, exemplars: 1000, seed: 1}          # obstacle FeNN (7.6.1.2)
  vegetation:
    generate: {scenario: fenn_vegetation, exemplars: 1000, seed: 2}    # vegetation FeNN, avoiding it (7.6.1.3)

stages:
  monolith:
    kind: monolith
    data: additive
    hidden: {from: 4, to: 12}     # 7.3.1
    repeats: 3
    train: &train
      max_epochs: 1500            # twice the 750 the field trials settled on (7.6.1.5)
      learning_rate: 0.002
      momentum: 0.5
      patience: 400
    fitness: [sse, steering_deviation]

  obstacle_fenn:
    kind: fenn
    data: dirt
    inputs: [range]
    hidden: {from: 4, to: 12}
    repeats: 3
    train: {<<: *train, max_epochs: 1000}   # FeNNs: 500 epochs in the field (7.6.1.5)
    fitness: [sse, steering_deviation]

  vegetation_fenn:
    kind: fenn
    data: vegetation
    inputs: [colour]
    hidden: {from: 4, to: 12}
    repeats: 3
    train: {<<: *train, max_epochs: 1000}
    fitness: [sse, steering_deviation]

  task:
    kind: tasknet
    data: additive
    fenns: [obstacle_fenn, vegetation_fenn]
    hidden: {from: 1, to: 12}
    repeats: 3
    train: *train
    fitness: [sse, steering_deviation]
