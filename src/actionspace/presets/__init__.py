"""Shipped TOML presets: the paper's experiments and hyperparameter tables."""
