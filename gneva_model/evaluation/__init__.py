"""Inference and scoring: goal sampling (NMS), predict, baselines, metrics on densities, evaluate, tuning."""
