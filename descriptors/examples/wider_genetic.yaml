# The thesis's wider genetic search (appendix B 2.1.6): besides hidden units and learning
# parameters, which sensors feed a FeNN ("automatic FeNN generation"), the resolution it reads
# them at and its pattern of connectivity are genes. A net read at half resolution has a quarter
# of the inputs, one with receptive fields only the weights its fields hold, so each costs what it
# trains: the search pays for what it tries.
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
    connectivity: [full, rows]          # rows: each hidden unit sees one band of every image's rows (Navlab's receptive fields)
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
