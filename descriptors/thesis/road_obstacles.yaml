# Road following with obstacles (thesis 7.5.1, training times 7.5.2.1). Stay on the road, avoid
# black blocks and a pit. Colour FeNN from a road-only world, range FeNN from an obstacle-only
# world (Figure 43), Task Net and monolith on the task's own data. The thesis chose 7 hidden units
# for the monolith, 5 colour FeNN, 7 range FeNN, 7 Task Net; 500 / 400 / 600 / 500 epochs
# (monolith 6,772,500 vs MAMMOTH 4,427,500 weight adjustments: 65%).
name: road_obstacles

data:
  road:                           # human driving on the road with obstacles
    generate: {scenario: road_obstacles, exemplars: 300, seed: 0}   # "300 Exemplars each ... (with a like-sized test set)"
  road_world:
    generate: {scenario: fenn_road, exemplars: 300, seed: 1}
  obstacle_world:
    generate: {scenario: fenn_obstacles, exemplars: 300, seed: 2}

stages:
  monolith:
    kind: monolith
    data: road
    hidden: {from: 4, to: 12}     # 7.3.1: candidates from "four or five" to "a dozen"
    repeats: 3                    # "Several versions of each network ... from different random weights" (7.5.2.1)
    train: &train
      max_epochs: 1000            # peaks came between 300 and 600 epochs (7.5.2.1)
      learning_rate: 0.002
      momentum: 0.5
      patience: 300
    fitness: [sse, steering_deviation]

  colour_fenn:
    kind: fenn
    data: road_world
    inputs: [colour]              # road features from the CCD camera
    hidden: {from: 2, to: 10}     # four hidden units suffice for road following (3.3.3, [Pomerleau91])
    repeats: 3
    train: *train
    fitness: [sse, steering_deviation]

  range_fenn:
    kind: fenn
    data: obstacle_world
    inputs: [range]               # obstacle features from the laser range finder
    hidden: {from: 4, to: 12}
    repeats: 3
    train: *train
    fitness: [sse, steering_deviation]

  task:
    kind: tasknet
    data: road                    # the same training set as the monolith (7.5.1)
    fenns: [colour_fenn, range_fenn]
    hidden: {from: 1, to: 12}
    repeats: 3
    train: *train
    fitness: [sse, steering_deviation]
