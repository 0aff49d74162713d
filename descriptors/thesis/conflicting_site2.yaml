# Simulated Slag Heap Site 2, conflicting obstacles, experiment #1 (thesis 7.6.2.3-7.6.2.7).
# Avoid dirt mounds, drive over vegetation mounds. Monolith 1924-H-11 against MAMMOTH:
# range FeNN 1024-H-11 + colour FeNN 900-H-11 + Task Net on their hidden units.
# The thesis's ANGEL found: monolith 5 hidden / 2150 epochs, range FeNN 7 / ~300 (slowest FeNN
# counted at 250), colour FeNN 5 / 250, Task Net 10 / 500 (7.6.2.7: 20M vs 1.85M weight adjustments).
name: conflicting_site2
seed: 0
concurrency: 20                   # "Often, ANGEL will be ... training twenty networks all at once" (B 2.1)

data:
  site2:                          # IODA driving on Site 2: monolith and Task Net data (7.6.2.4, 7.6.2.6)
    generate: {scenario: conflicting_site2, exemplars: 1000, seed: 0}  # 1000 train + 1000 distinct test
  dirt:                           # FeNN world of dirt mounds only (7.6.2.5, Figure 45)
    generate: {scenario: fenn_dirt, exemplars: 1000, seed: 1}
  vegetation:                     # the same world with green mounds, to be avoided (7.6.2.5)
    generate: {scenario: fenn_vegetation, exemplars: 1000, seed: 2}

stages:
  monolith:
    kind: monolith                # all 1924 inputs: range (1024) + colour (900)
    data: site2
    hidden: {from: 1, to: 12}     # 7.3.1: candidates "started around four or five ... as high as a dozen"
    repeats: 3                    # different random initial weights per size (B 2.1)
    train: &train
      max_epochs: 3000            # peak came at 2150 epochs (7.6.2.4)
      learning_rate: 0.002        # 3.3.3 footnote: "a learning rate of 0.002, and a momentum term of 0.5"
      momentum: 0.5
      patience: 500               # stop when test error has not improved for a long while (3.3.3)
      checkpoint_every: 50
    fitness: [sse, steering_deviation]   # deviation % from the IODA is the task metric (7.6.2.3)

  range_fenn:
    kind: fenn
    data: dirt
    inputs: [range]               # 1024-H-11
    hidden: {from: 1, to: 12}
    repeats: 3
    train: {<<: *train, max_epochs: 800}  # FeNNs peaked within ~300 epochs; Figure 4 ran 800
    fitness: [sse, steering_deviation]
    winners: {by: consistent, count: 1}   # 3.3.3 / Figure 4: the consistently good size across repeats

  colour_fenn:
    kind: fenn
    data: vegetation
    inputs: [colour]              # 900-H-11
    hidden: {from: 1, to: 12}
    repeats: 3
    train: {<<: *train, max_epochs: 800}
    fitness: [sse, steering_deviation]
    winners: {by: consistent, count: 1}

  task:
    kind: tasknet
    data: site2                   # "trained on the same raw data as the monolithic" net (7.6.2.6)
    fenns: [range_fenn, colour_fenn]   # inputs = the two winners' hidden units (7 + 5 = 12 in the thesis)
    hidden: {from: 1, to: 12}     # ANGEL chose 10 (7.6.2.6)
    repeats: 3
    train: {<<: *train, max_epochs: 1000}  # peak at 500 epochs (7.6.2.6)
    fitness: [sse, steering_deviation]
