# The paper's toy experiment (Section V): reward = 10 x the longest chain; head (torso) and neck fixed,
# six links added, 5 lengths x 5 sizes, batch 32, 1000 iterations.
#   robonet run recipes/toy.yaml [--out DIR] [--seed N] [--profile quick]
# Why beta = 300 and the temperature schedule: docs/generator.md.
experiment: toy
seed: 0
threads: 1                           # torch threads (1 is fastest on a shared 2-core machine)
space:
  max_nodes: 8                       # head + neck + six links
  # Ant-v5's segment lengths 0.2*sqrt(2) and 0.4*sqrt(2) and three between; 10 x 7 x 0.4*sqrt(2) = 39.6
  lengths: [0.28284271247461906, 0.35355339059327373, 0.42426406871192857, 0.4949747468305834, 0.5656854249492381]
  sizes: [0.04, 0.06, 0.08, 0.10, 0.12]
  neck: [4, 2]                       # the neck's option indices: the longest length, the middle size
reward:
  scale: 10.0
  beta: 300.0                        # sample proportionally to R^300: 97% of the mass on maximum-length designs
generator:                           # the same section as the co-design recipes'
  loss: tb                           # tb | subtb | db (docs/generator.md)
  batch_size: 32
  iterations: 1000
  lr: 1.0e-3                         # a smaller policy and step than the defaults (3e-3, 64 x 3 layers),
  lr_log_z: 1.0                      # and a larger step for log Z: it travels ~100 nats from the first batch's
  lr_decay_to: 0.05                  # both fall along a cosine to 5% over the iterations (the default)
  updates: 1                         # one step per batch and no replay (the defaults are 4 and 16): the toy
  replay: 0                          # meets its figures without them, in a quarter of the loss's time
  hidden: 32
  layers: 2
  joint_rank: 8
  temperature:                       # 1 + beta(t) (Eq. 6): from 2 (explore) towards 1 (on-policy)
    schedule: {beta_init: 1.0, decay: 0.5, step_size: 100, delay: 0}
  epsilon: 0.0
  grad_clip: 10.0
  checkpoint_every: 100
  progress: true

profiles:
  quick:                             # a smoke run in seconds
    generator: {iterations: 50, checkpoint_every: 25}
