"""Inference and scoring: NMS, predict, baselines, density metrics, road prior, evaluate, tuning."""
