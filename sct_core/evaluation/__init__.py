"""Batch evaluation: fixed-round scheduling on local or Ray workers, resumable results, the
paper-shaped tables with Wilson intervals and the sensitivity plot (`vla-sct eval` / `sweep`)."""
