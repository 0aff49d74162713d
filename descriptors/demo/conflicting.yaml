# The demo: MAMMOTH against a monolith on the simulator's conflicting-obstacle task (thesis 7.6.2),
# small enough for a few minutes on a 2-core laptop. Avoid dirt mounds, drive over vegetation.
# FeNN sweeps (range on a dirt-only world, colour on a vegetation-only world) train in parallel;
# the Task Net sweep trains on the winners' cached hidden activations; the monolith sweep on raw inputs.
name: demo-conflicting
seed: 0
concurrency: 64
max_bundle: 6                     # bundles small enough to spread over the workers

data:
  site2: {generate: {scenario: conflicting_site2, exemplars: 500, seed: 0}}   # monolith + Task Net data
  dirt: {generate: {scenario: fenn_dirt, exemplars: 500, seed: 1}}           # range FeNN world
  vegetation: {generate: {scenario: fenn_vegetation, exemplars: 500, seed: 2}}  # colour FeNN world

stages:
  monolith:
    kind: monolith                # 1924-H-11, range + colour
    data: site2
    hidden: [2, 4, 6, 8]
    repeats: 2
    train: &train
      max_epochs: 5000
      learning_rate: 0.01         # 0.002 learns these nets too, but needs ~5x the epochs (angel/experiment.py)
      momentum: 0.5
      eval_every: 10
      patience: 500
      checkpoint_every: 100
    fitness: [sse, steering_deviation]

  range_fenn:
    kind: fenn
    data: dirt
    inputs: [range]               # 1024-H-11
    hidden: [2, 4, 6, 8]
    repeats: 2
    train: *train
    fitness: [sse, steering_deviation]
    winners: {by: consistent, count: 1}

  colour_fenn:
    kind: fenn
    data: vegetation
    inputs: [colour]              # 900-H-11; trained to AVOID vegetation (its output is not the task's)
    hidden: [2, 4, 6, 8]
    repeats: 2
    train: *train
    fitness: [sse, steering_deviation]
    winners: {by: consistent, count: 1}

  task:
    kind: tasknet
    data: site2
    fenns: [range_fenn, colour_fenn]
    hidden: [4, 8, 12]
    repeats: 2
    train: {<<: *train, max_epochs: 8000}   # tiny nets: epochs are cheap
    fitness: [sse, steering_deviation]
