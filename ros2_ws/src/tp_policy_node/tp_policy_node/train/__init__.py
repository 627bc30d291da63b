"""Training: config, the plain training loop, EMA, learning-rate schedule, DDP helpers, logs."""
