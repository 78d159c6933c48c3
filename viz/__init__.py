"""Visualization sinks (Rerun). Turning them off changes no result."""
