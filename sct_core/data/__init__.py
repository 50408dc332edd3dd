"""Demonstration datasets: `collect` (expert rollouts -> parquet) and `dataset` (schema, loading)."""
