"""Experiments: each module runs with ``python -m experiments.<name>`` and writes under experiments/results/."""
