# The thesis's wider genetic search (appendix B 2.1.6): besides hidden units and learning
# parameters, which sensors feed a FeNN ("automatic FeNN generation") and the resolution it reads
# them at are genes. A net read at half resolution has a quarter of the inputs, so it costs a
# quarter of the weight adjustments: the search pays for what it tries.
name: wider_genetic
seed: 3

data:
  site2:
    generate: {scenario: conflicting_site2, exemplars: 500, seed: 0}

stages:
  fenn:
    kind: fenn
    data: site2
    inputs: {any_of: [range, colour]}   # range; colour; range + colour
    resolution: [1, 2, 4]               # 16 x 64 range -> 8 x 32 -> 4 x 16; 3 x 15 x 20 colour -> 3 x 8 x 10 -> 3 x 4 x 5
    hidden: {from: 1, to: 12}
    repeats: 2
    train: {max_epochs: 1000, learning_rate: [0.005, 0.02]}
    chooser: {kind: genetic, population: 6, generations: 3}
  task:
    kind: tasknet
    data: site2
    fenns: [fenn]
    hidden: [2, 4, 8]
    train: {max_epochs: 1000, learning_rate: 0.02}
