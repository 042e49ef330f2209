"""Benchmarks: commands that print figures (time, memory, iterations, ratios against a baseline
measured in the same run). Never imported by a running agent."""
