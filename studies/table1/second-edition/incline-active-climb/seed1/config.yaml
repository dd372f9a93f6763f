experiment: codesign
imports: []
seed: 1
threads: 1
terrain:
  name: incline
space:
  max_nodes: 10
  lengths:
  - 0.2
  - 0.3
  - 0.4
  - 0.5
  - 0.6
  sizes:
  - 0.04
  - 0.06
  - 0.08
  - 0.1
  - 0.12
  gears:
  - 30.0
  - 60.0
  - 90.0
  - 120.0
  - 150.0
  costs:
  - 1.0
  - 2.0
  - 3.0
  - 4.0
  - 5.0
  kinds: null
  root_kind: torso
  torso_radius: 0.25
  initial: null
generator:
  sampler: active
  batch_size: 16
  iterations: 12
  lr: 0.001
  lr_log_z: 0.1
  lr_decay_to: 1.0
  hidden: 64
  layers: 3
  joint_rank: 8
  temperature:
    schedule:
      beta_init: 1.0
      decay: 0.3
      step_size: 2.0
      delay: 4.0
    offset: 1.0
    scale: 1.0
  epsilon: 0.02
  grad_clip: 10.0
  loss: tb
  subtb_lambda: 0.9
  updates: 16
  replay: 16
  replay_capacity: 64
  checkpoint_every: 1
  progress: false
  design_ppo:
    epochs: 4
    clip_epsilon: 0.2
    entropy_coeff: 0.01
    critic_coeff: 0.5
    critic_hidden: 64
  active:
    model: gp
    acquisition: ucb
    kappa: 0.1
    xi: 0.0
    steps: 20
    oversample: 5
    local: 5
    climb: 4
evaluation:
  policy: scratch
  backend: process
  workers: null
  time_limit_s: null
  address: null
  ppo:
    num_envs: 16
    steps_per_env: 64
    epochs: 10
    minibatch_size: 512
    lr: 0.001
    gamma: 0.99
    gae_lambda: 0.95
    clip_epsilon: 0.2
    entropy_coeff: 0.0
    critic_coeff: 0.5
    max_grad_norm: 0.5
    hidden:
    - 64
    - 64
    init_log_std: -1.6
    normalize_obs: true
    normalize_reward: true
    obs_clip: 10.0
    max_step_reward: 1000.0
    final_window: 0.1
    env:
      max_episode_steps: 250
      frame_skip: 5
      healthy_reward: 0.5
      forward_reward_weight: 1.0
      ctrl_cost_weight: 0.0
      contact_cost_weight: 0.0
      integrator: RK4
      reset_noise_scale: 0.1
      include_contact_forces: false
      num_threads: 1
      max_speed: 50.0
      node_observations: false
  shared:
    hidden: 32
    rounds: 1
    shared_trunk: true
    log_std: shared
    merge_rate: 1.0
    transfer: all
    epochs: null
budget:
  rule: cost_coded
  base: 8000.0
  per_cost: 400.0
  per_node: 50000
  cap: 20000
  granularity: 1024
  total: 5000000
rewards:
- name: rate
  mode: projected
  full_budget: 100000
  window: 0.5
  anchor: fit
- name: cost_penalty
  weight: 20.0
- name: log_reward
  kind: exp
  scale: 0.02
final:
  budget: 100000
  top_k: 1
  finalists: 10
  second_look: full
  quality_seeds: 3
  batch_size: null
  candidates: search
  efficiency_points:
  - 0.25
  - 0.5
  rank_by: score
  model: gp
  distinct: 3
  shared_finetune: true
  video_frames: 0
  video_format: mp4
