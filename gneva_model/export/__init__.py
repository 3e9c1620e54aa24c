"""Outputs for people and other tools: viz, Foxglove, INTERACTION submissions, density plots."""
