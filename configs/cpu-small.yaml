# A small RGBD ViT at 64×64 that learns something visible in minutes on a 2-core CPU, from random weights.
# Both encoders are 4-block ViTs of width 192 on 8×8 patches; with random weights the whole map encoder trains,
# its embeddings included.
model:
  rgbd_vit: vit_tiny_patch16_224
  map_vit: vit_tiny_patch16_224
  rgbd_width: 192
  rgbd_depth: 4
  rgbd_heads: 3
  patch: 8
  map_width: 192
  map_depth: 4
  map_heads: 3
  map_patch: 8
  img_size: 64
  map_img_size: 64
  embed_dim: 128
  map_trainable_blocks: 4
  map_train_embeddings: true
  init: random
data:
  img_size: 64
  map_img_size: 64
  batch_size: 32
  workers: 2
  shuffle_buffer: 500
optim:
  lr: 0.0005
  weight_decay: 0.05
  warmup_steps: 50
epochs: 10
log_every: 10
checkpoint_every: 200
