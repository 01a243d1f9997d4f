"""Command-line tools: launcher, replay, analysis."""
