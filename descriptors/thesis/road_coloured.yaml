# Road following with coloured obstacles (thesis 7.5.2): the road world of 7.5.1 with blue,
# green and yellow blocks. Same nets and training as 7.5.1: "approximately 600 epochs" each,
# 300 exemplars, hidden units as chosen there (7 / 5 / 7 / 7).
name: road_coloured

data:
  road:
    generate: {scenario: road_coloured, exemplars: 300, seed: 0}
  road_world:
    generate: {scenario: fenn_road, exemplars: 300, seed: 1}
  obstacle_world:
    generate: {scenario: fenn_obstacles, exemplars: 300, seed: 2}

stages:
  monolith:
    kind: monolith
    data: road
    hidden: {from: 4, to: 12}     # 7.3.1
    repeats: 3
    train: &train
      max_epochs: 1000            # "approximately 600 epochs ... for each network to train"
      learning_rate: 0.002
      momentum: 0.5
      patience: 300
    fitness: [sse, steering_deviation]

  colour_fenn:
    kind: fenn
    data: road_world
    inputs: [colour]
    hidden: {from: 2, to: 10}
    repeats: 3
    train: *train
    fitness: [sse, steering_deviation]

  range_fenn:
    kind: fenn
    data: obstacle_world
    inputs: [range]
    hidden: {from: 4, to: 12}
    repeats: 3
    train: *train
    fitness: [sse, steering_deviation]

  task:
    kind: tasknet
    data: road
    fenns: [colour_fenn, range_fenn]
    hidden: {from: 1, to: 12}
    repeats: 3
    train: *train
    fitness: [sse, steering_deviation]
