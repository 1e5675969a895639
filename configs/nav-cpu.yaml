# Downstream ObjectNav with frozen encoders, sized for a 2-core CPU: per encoder, behaviour cloning on 450
# shortest-path demonstrations (30 houses × 15) and online evaluation on 200 episodes in 20 unseen houses.
# Demonstration features are computed once per encoder and cached (OUT/cache); see bench/nav_speed.py.
task: objectnav
train_scenes: [procedural:1000-1029]
val_scenes: [procedural:2000-2019]
train_per_scene: 15
val_per_scene: 10
seed: 0
env:
  image_size: 64        # the cpu-small encoder's input size: frames are rendered at it, never resized
  max_steps: 500        # R2R-CE's limit; an agent that never calls stop walks all of it
policy:
  hidden: 256
  visual_dim: 256
  goal_dim: 64
  action_dim: 32
  dropout: 0.1
bc:
  epochs: 30
  batch_size: 16
  lr: 0.001
  inflection: true
  dagger_rounds: 0      # e.g. 2 with dagger_beta 0.75: each round rolls out every training episode once more
num_envs: 8
encoder_batch: 64
chunk_episodes: 32
n_boot: 1000
threads: 1
