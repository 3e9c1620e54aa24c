"""Training: the two-stage loop, schedules, the training log, run directories and checkpoints."""
