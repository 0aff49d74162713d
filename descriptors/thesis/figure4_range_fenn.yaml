# Figure 4 (thesis 3.3.3): ANGEL's output for a range FeNN. 12 nets, 1..12 hidden units, the
# same inputs and outputs, each trained 800 epochs with the test error recorded every epoch.
# The two best on the test set had 9 hidden units (at 141 epochs) and 12 (at 212); repeat
# training showed 9 to be consistently good -- hence repeats and winners.by: consistent.
name: figure4_range_fenn

data:
  obstacles:                      # a range-only FeNN world: large obstacles to avoid (7.5.1, Figure 43)
    generate: {scenario: fenn_obstacles, exemplars: 1000, seed: 0}   # 1000 train + 1000 distinct test (7.4)

stages:
  range_fenn:
    kind: fenn
    data: obstacles
    inputs: [range]               # the 16 x 64 range image: 1024-H-11 (7.3.2.2)
    hidden: {from: 1, to: 12}     # Figure 4's third axis
    repeats: 3                    # "Repeat training (with different random weights)"
    train:
      max_epochs: 800             # "each network was trained for 800 epochs"
      eval_every: 1               # test error at every epoch (the surface of Figure 4)
      learning_rate: 0.002        # 3.3.3 footnote
      momentum: 0.5
      checkpoint_every: 10        # Figure 4's epoch axis is in steps of 10
      # no patience: run the full 800 epochs to draw the whole surface
    fitness: [sse, steering_deviation]   # the vertical axis is summed output error
    winners: {by: consistent, count: 1}  # 9 hidden units over 12
