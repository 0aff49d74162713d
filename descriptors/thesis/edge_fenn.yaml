# The neural edge FeNN (thesis 6.4.1.3): a 7 x 7 retina -> "edge near the centre?" on 900
# artificial edge images (25% blank, the rest lines or steps, 2/3 of those near the centre),
# noise up to 4%. "Training progressed for 2000 epochs"; 7 hidden units were best (6.4).
name: edge_fenn

data:
  edges:
    generate: {scenario: edges, exemplars: 900, seed: 0}   # "a training set of nine hundred 7 x 7 images"

stages:
  edge_fenn:
    kind: fenn
    data: edges
    inputs: [retina]              # 49-H-1
    hidden: {from: 1, to: 12}
    repeats: 3
    train:
      max_epochs: 2000            # 6.4.1.3
      learning_rate: 0.05         # the edge task learns slowly at 0.002 under ANGEL's 1/sqrt(fan_in) steps (angel/demo.py)
      momentum: 0.5
      patience: 400
    fitness: [sse, classification_error]
    winners: {by: consistent, count: 1}
