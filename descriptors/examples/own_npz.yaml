# Your own data: an NPZ file in the documented format (mammoth_core.data.npz), here the tiny
# tiny_sensors.npz beside this file: 64 + 64 exemplars, modalities sonar (16) and camera (24),
# 3 one-hot classes. Made with mammoth_core.data.npz.save_npz from a mammoth_core Dataset.
# Relative paths resolve against this file's folder.
name: own_npz
seed: 7
concurrency: 4
budget: 50_000_000               # weight adjustments; stages are funded in order, within it

data:
  sensors:
    path: tiny_sensors.npz

stages:
  sonar_fenn:
    kind: fenn
    data: sensors
    inputs: [sonar]               # 16-H-3
    hidden: {from: 1, to: 8}
    repeats: 2
    train: &train
      max_epochs: 500
      learning_rate: [0.05, 0.2]  # a list is swept
      momentum: 0.5
      patience: 100
    fitness: [classification_error, sse]
    winners: {by: best, count: 2, fitness: sse}   # the Task Net tries both winners

  camera_fenn:
    kind: fenn
    data: sensors
    inputs: [camera]              # 24-H-3
    hidden: [2, 4, 6]
    repeats: 2
    train: *train
    fitness: [classification_error, sse]

  task:
    kind: tasknet
    data: sensors
    fenns: [sonar_fenn, camera_fenn]   # inputs: 2 x (sonar winner) x (camera winner) combinations
    hidden: [2, 3, 4]
    repeats: 2
    train: *train
    fitness: [classification_error, sse]
    chooser: {kind: random, samples: 8}   # of 2 combinations x 3 sizes x 2 rates = 12 points

  monolith:
    kind: monolith
    data: sensors                 # all 40 inputs
    hidden: {from: 1, to: 16}
    extra_layers: [[], [4]]       # with and without a second hidden layer of 4
    train: *train
    fitness: [classification_error, sse]
    chooser: {kind: genetic, population: 6, generations: 4}
