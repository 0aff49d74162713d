# The built-in default job (`angel demo`): sweep hidden units x initial weights for the thesis's
# edge-detector FeNN (6.4.1.3) on the built-in 7 x 7 edge images. Seconds on a laptop CPU.
# Kept equal to angel/demo.py's settings (a test checks).
name: default

data:
  edges:
    generate: {scenario: edges, exemplars: 900, seed: 0}   # 900 training + 900 distinct test images

stages:
  edge_fenn:
    kind: fenn
    data: edges                   # 49 inputs (one "retina" modality), 1 output
    hidden: [1, 2, 3, 4, 6, 8, 12]
    repeats: 3                    # seeds per size: the spread shows the consistently good size
    train:
      max_epochs: 2000            # the thesis trained its edge FeNN 2000 epochs
      learning_rate: 0.1          # 0.002 learns this task slowly under 1/sqrt(fan_in) steps (angel/demo.py)
      momentum: 0.5
      patience: 400               # stop when test error has not improved for 400 epochs
    fitness: [sse, classification_error]
