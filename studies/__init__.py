"""The paper's experiments, on top of the orchestrator: ``orchestrator reproduce`` (:mod:`.reproduce`),
the fast-against-explicit MPC transition study of Table 9 (:mod:`.transition_study`) and the
threshold study (:mod:`.threshold_study`); the report's tables in :mod:`.tables`, its figures in
:mod:`viz.figures`."""
