"""Solvers on plain data: PWA identification, integrated scheduling, MPC. None imports the orchestrator or viz."""
