"""Headless simulation: scene setup from a scenario, closed-loop runs, metrics, plots."""
