"""Evaluation: metrics, baselines, the held-out and unseen-ball experiment, the report and its plots."""
