# The quick demo: the thesis's edge-detector FeNN (6.4.1.3) on the built-in 7x7 edge images,
# a hidden-unit x seed sweep through a local coordinator and two workers in well under a minute.
name: demo-edges
seed: 0
concurrency: 64
max_bundle: 6
data:
  edges: {generate: {scenario: edges, exemplars: 900, seed: 0}}   # 900 train + 900 distinct test
stages:
  edge_fenn:
    kind: fenn
    data: edges
    hidden: [1, 2, 4, 8, 12]
    repeats: 2
    train:
      max_epochs: 1500
      learning_rate: 0.1          # the edge task learns slowly at the thesis's 0.002 (see demo_config)
      momentum: 0.5
      patience: 300
      checkpoint_every: 250
    fitness: [sse, classification_error]
