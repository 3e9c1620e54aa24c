"""End-to-end runs: the paper's protocols (and their plots) and the synthetic demo."""
