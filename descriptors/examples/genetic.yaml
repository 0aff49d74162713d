# A genetic search over hidden units, hidden layers and learning parameters ("The Future of
# ANGEL", appendix B 2.1.6), for the Site-2 monolith: 64 sizes x 2 layer layouts x 4 learning
# rates x 2 momenta = 1024 points, of which 8 generations of 12 are trained.
name: genetic_monolith
seed: 1

chooser: {kind: genetic, population: 12, generations: 8, mutation: 0.3, crossover: 0.7}

data:
  site2:
    generate: {scenario: conflicting_site2, exemplars: 1000, seed: 0}

stages:
  monolith:
    kind: monolith
    data: site2
    hidden: {from: 1, to: 64}
    extra_layers: [[], [5]]       # 7.3.1: "an additional hidden [layer] of five nodes" sometimes
    repeats: 2                    # fitness of a point: mean over its repeats (winners.by: consistent)
    train:
      max_epochs: 3000
      learning_rate: [0.001, 0.002, 0.005, 0.01]
      momentum: [0.5, 0.9]
      patience: 400
    fitness: [sse, steering_deviation]
