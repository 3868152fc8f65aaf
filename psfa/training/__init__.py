"""Training: losses, two-pass style swapping + joint training, presets, checkpoints."""
