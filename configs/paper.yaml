# The paper's pre-training (§3.5): ViT-B/16 RGBD encoder at 224 and ViT-B/32 map encoder at 224, both from OpenAI
# CLIP (QuickGELU towers; for open_clip's own ViT-B-* weights drop "_quickgelu" from the names). Name the local
# weights files: model.rgbd_weights=ViT-B-16.pt model.map_weights=ViT-B-32.pt (required). The map encoder's last
# three blocks trainable, batch 994, 100 epochs, AdamW. The paper gives no learning rate or schedule: these are
# CLIP fine-tuning values (open_clip), warm-up then cosine.
# Run on 8 GPUs:  torchrun --nproc_per_node 8 -m ego2map.cli train --config configs/paper.yaml --data DATA \
#                  --out RUN model.rgbd_weights=ViT-B-16.pt model.map_weights=ViT-B-32.pt
# data.batch_size is per process: 8 × 124 = 992 (the paper's 994 is not divisible by a power of two).
model:
  rgbd_vit: vit_base_patch16_clip_quickgelu_224
  map_vit: vit_base_patch32_clip_quickgelu_224
  img_size: 224
  map_img_size: 224
  embed_dim: 512
  map_trainable_blocks: 3
  init: clip
data:
  img_size: 224
  map_img_size: 224
  batch_size: 124
  workers: 8
  shuffle_buffer: 5000
optim:
  lr: 0.0001
  weight_decay: 0.2
  warmup_steps: 2000
epochs: 100
log_every: 50
checkpoint_every: 2000
