"""Campaigns: many simulated flights at once, summaries, robustness maps, gain tuning."""
