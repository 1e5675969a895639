"""Pre-training: data loading, configuration, the training loop and distributed set-up."""
