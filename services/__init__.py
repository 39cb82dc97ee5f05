"""PlanRL's processes: thin shells around the library in ``common`` (actor, learner, evaluator, runs)."""
