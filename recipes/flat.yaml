# RoboNet on flat ground (the paper's Section VI, flat terrain): Algorithm 1 at the paper's scale.
#   robonet run recipes/flat.yaml --profile quick                 # 9-17 minutes on 2 cores (measured on three hosts, studies/table1/README.md)
#   robonet run recipes/flat.yaml --profile quick --profile vanilla-gflownet
#   robonet run recipes/flat.yaml --profile quick --profile random-search
#   robonet run recipes/flat.yaml --profile quick --profile transform2act    # the Transform2Act-style baseline
#   robonet run recipes/flat.yaml --profile quick --profile shared-policy    # combines with the two above too
#   robonet run recipes/flat.yaml                                 # paper scale: 400 x 32 designs, ~5e9 steps
# How each part maps to the paper's equations: docs/recipes.md and docs/rewards.md.
experiment: codesign
seed: 0
threads: 1
terrain: {name: flat}
space:
  max_nodes: 8                          # the torso and up to 7 links
  lengths: [0.2, 0.3, 0.4, 0.5, 0.6]    # 5 options each: 625 attachment choices per slot
  sizes: [0.04, 0.06, 0.08, 0.10, 0.12]
  gears: [30, 60, 90, 120, 150]
  costs: [1, 2, 3, 4, 5]                # cost codes: more budget for costlier links (Eq. 5)
generator:
  sampler: gflownet
  batch_size: 32
  iterations: 400
  lr: 1.0e-3
  lr_log_z: 0.1
  lr_decay_to: 1.0                      # constant learning rates (the default decays them over the iterations),
  updates: 1                            # one step per batch and no replay of the best designs: the co-design
  replay: 0                             # default (the generator's defaults are tuned on cheap rewards, docs/generator.md)
  hidden: 64
  layers: 3
  temperature:                          # 1 + beta(t), Eq. 6: explore early, on-policy late
    schedule: {beta_init: 1.0, decay: 0.1, step_size: 10, delay: 50}
  epsilon: 0.02
evaluation:
  backend: process
  workers: null                         # one per core
  time_limit_s: null
  ppo: {}                               # PPOConfig defaults (docs/evaluation.md)
budget:                                 # per candidate: 150k + 10k per cost code, at most 450k (the paper's)
  rule: cost_coded
  base: 150000
  per_cost: 10000
  cap: 450000
rewards:
  - {name: rate, mode: projected, full_budget: 5000000, window: 0.5, anchor: fit}   # Eq. 4
  - {name: cost_penalty, weight: 100.0}                                            # Eq. 5: R - w C
  - {name: log_reward, kind: exp, scale: 0.01}                                     # R = exp(score / 100)
final:
  budget: 5000000                       # K
  finalists: 10                         # the best-scored of the whole search, each trained for K (second_look: full):
  second_look: full                     # a K-training ranks them far better than another short look (docs/results.md)
  top_k: 1                              # the best of them by that return is measured (design_quality)
  distinct: 3                           # no two finalists within two links of each other (docs/results.md)

profiles:
  quick:                                # the same algorithm, sized for two cores
    generator: {batch_size: 16, iterations: 12, temperature: {schedule: {beta_init: 1.0, decay: 0.3, step_size: 2, delay: 4}},
                updates: 16, replay: 16}   # 12 batches learnt from 16 times each, with 16 of the best 64 designs
                                        # replayed: the generator learns from its few evaluations (studies/generator_steps.md)
    budget: {base: 8000, per_cost: 400, cap: 20000, granularity: 1024,
             total: 5000000}           # the whole run, final stage and quality trainings included
    evaluation:                         # 250-step episodes, so that a 20k-step budget still ends episodes;
      ppo:                              # a quieter initial policy learns faster at small budgets (docs/evaluation.md)
        {num_envs: 16, steps_per_env: 64, init_log_std: -1.6, env: {max_episode_steps: 250}}
    rewards:
      - {name: rate, mode: projected, full_budget: 100000, window: 0.5, anchor: fit}
      - {name: cost_penalty, weight: 20.0}
      - {name: log_reward, kind: exp, scale: 0.02}
    final: {budget: 100000}
  paper-algorithm1:                     # the paper's Algorithm 1 exactly: the top-k of a fresh on-policy batch, no second
    final: {candidates: batch, finalists: 3, top_k: 3, second_look: seed, distinct: 0}   # look (the quality trainings still measure what it found)
  active:                              # the generator trained between evaluations on a score model's acquisition,
    generator: {sampler: active}       # every evaluation replayed (docs/generator.md)
  vanilla-gflownet:                     # the paper's GFlowNet baseline: final return, one budget (the cap) for all, no cost
    budget: {rule: fixed}                # every design gets the cap
    rewards:                             # entries keep the fields they leave out (log_reward's scale) from
      - {name: rate, mode: final}        # the same-named entry before: quick's 0.02 after quick, 0.01 alone
      - {name: log_reward}
  random-search:                        # uniform designs, the same budget rule, no learning
    generator: {sampler: random}
  shared-policy:                        # knowledge propagation: every candidate fine-tunes one graph policy shared
    evaluation:                         # by all designs, which learns from every candidate (docs/shared_policy.md);
      {policy: shared, shared: {transfer: trunk, epochs: 5}}   # fresh heads on the shared trunk rank designs,
                                        # with 5-epoch fine-tunes too, at 1.3x the frames/s (studies/score_predictivity.md)
  transform2act:                        # Transform2Act-style baseline (docs/baselines.md): PPO on the design policy,
    generator: {sampler: transform2act, temperature: 1.0, epsilon: 0.0}   # rewarded by the control return;
    evaluation:                         # control by the shared graph policy; one budget (the cap), no cost;
      {policy: shared, shared: {epochs: 5}}   # 5-epoch fine-tunes keep a run within 30 min on 2 cores
    budget: {rule: fixed}
    rewards:
      - {name: rate, mode: final}
      - {name: log_reward}
    final: {shared_finetune: false}     # the others' final stage: the top-k from scratch for K, nothing more
